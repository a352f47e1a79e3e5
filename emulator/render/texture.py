"""Printed planes: a plane primitive whose name has a texture (the calibration board).

The GL renderer samples the texture in its fragment shader (mipmapped, anisotropic);
the NumPy renderer has no textures in its polygon fill, so it draws a textured plane
with `TexturedPlanes` after the polygons: every pixel's ray (undistorted exactly, as the
lens map's) meets the plane, and the texture is sampled there from the mip level whose
texels match the pixel's footprint, 2 x 2 rays per pixel. It is drawn over the scene:
nothing in front of a printed plane hides it in that renderer (the board is held up to
the cameras, in front of the arm).

A texture is grey (H, W) uint8; its row 0 is the plane's local y = -size_y / 2, its
column 0 local x = -size_x / 2 (the plane is centred on its pose, as every plane).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from protocol.cameras import CameraCalibration

from .distortion import UNDISTORT_CRITERIA
from .geometry import Primitive
from .underwater import UnderwaterLook, shade

SUBSAMPLES = 2  # rays per pixel along each axis
Textures = Mapping[str, np.ndarray]


def check_textures(textures: Textures | None) -> dict[str, np.ndarray]:
    """The textures as contiguous grey uint8 images, each named."""
    out = {}
    for name, image in (textures or {}).items():
        image = np.ascontiguousarray(image)
        if image.dtype != np.uint8 or image.ndim != 2 or min(image.shape) < 2:
            raise ValueError(f"texture {name!r} must be a grey (H, W) uint8 image")
        out[str(name)] = image
    return out


def _subpixel_rays(calibration: CameraCalibration) -> np.ndarray:
    """Undistorted normalised coordinates of 2 x 2 points in every pixel, (S, H, W, 2)."""
    w, h = calibration.width, calibration.height
    offsets = (np.arange(SUBSAMPLES) + 0.5) / SUBSAMPLES - 0.5
    rays = []
    for dy in offsets:
        for dx in offsets:
            us, vs = np.meshgrid(np.arange(w) + dx, np.arange(h) + dy)
            pixels = np.stack([us, vs], axis=-1).reshape(-1, 1, 2).astype(np.float64)
            n = cv2.undistortPoints(
                pixels, calibration.K(), calibration.dist(), criteria=UNDISTORT_CRITERIA
            )
            rays.append(n.reshape(h, w, 2))
    return np.stack(rays)


class TexturedPlanes:
    """The NumPy renderer's printed planes (see the module docstring)."""

    def __init__(
        self, calibration: CameraCalibration, look: UnderwaterLook, textures: Textures
    ) -> None:
        self.look = look
        self.textures = check_textures(textures)
        self.fx = float(calibration.fx)
        self._pyramids = {name: _pyramid(image) for name, image in self.textures.items()}
        self._rays = _subpixel_rays(calibration).astype(np.float32) if self.textures else None

    def draw(
        self, image: np.ndarray, primitives: Sequence[Primitive], T_camera_base: np.ndarray
    ) -> None:
        """Paint every textured plane of ``primitives`` into ``image`` (BGR uint8), in place."""
        for primitive in primitives:
            if primitive.shape == "plane" and primitive.name in self.textures:
                self._draw(image, primitive, T_camera_base @ np.asarray(primitive.pose, float))

    def _draw(self, image: np.ndarray, primitive: Primitive, T: np.ndarray) -> None:
        R, t = T[:3, :3], T[:3, 3]
        normal = R[:, 2]
        if abs(float(normal @ t)) < 1e-9:
            return  # seen edge-on
        rays = self._rays
        d = np.concatenate([rays, np.ones((*rays.shape[:-1], 1), np.float32)], axis=-1)
        denominator = d @ normal.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (normal @ t) / denominator
        points = d * s[..., None] - t.astype(np.float32)
        local = points @ R.astype(np.float32)  # (S, H, W, 3) in the plane's frame
        sx, sy = primitive.size
        pyramid = self._pyramids[primitive.name]
        _base_h, base_w = pyramid[0].shape
        depth = float(np.linalg.norm(t))
        footprint_m = depth / self.fx / SUBSAMPLES
        texels = max(footprint_m * base_w / sx, 1.0)  # texels of level 0 per ray
        level = int(np.clip(np.floor(np.log2(texels)), 0, len(pyramid) - 1))
        texture = pyramid[level]
        th, tw = texture.shape
        u = ((local[..., 0] / sx + 0.5) * tw - 0.5).astype(np.float32)
        v = ((local[..., 1] / sy + 0.5) * th - 0.5).astype(np.float32)
        behind = ~(s > 0)
        u[behind] = -10.0
        padded = cv2.copyMakeBorder(texture, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
        alpha_src = np.zeros_like(padded)
        alpha_src[1:-1, 1:-1] = 255
        values, cover = [], []
        for k in range(len(u)):
            args = (u[k] + 1.0, v[k] + 1.0, cv2.INTER_LINEAR, None, cv2.BORDER_CONSTANT, 0)
            values.append(cv2.remap(padded.astype(np.float32), *args))
            cover.append(cv2.remap(alpha_src.astype(np.float32), *args))
        value = np.mean(values, axis=0) / 255.0
        alpha = np.mean(cover, axis=0) / 255.0
        shaded = self._shaded(primitive, R, t)
        dark, light = shaded[0], shaded[1]
        with np.errstate(invalid="ignore", divide="ignore"):
            grey = np.where(alpha > 0, value / np.maximum(alpha, 1e-6), 0.0)
        colour = dark + grey[..., None] * (light - dark)
        out = image.astype(np.float32) * (1.0 - alpha[..., None]) + colour * alpha[..., None]
        np.copyto(image, np.clip(np.rint(out), 0, 255).astype(np.uint8))

    def _shaded(self, primitive: Primitive, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The plane's black and its white, lit at its centre, (2, 3) BGR 8-bit units."""
        rgb = np.array([[0.0, 0.0, 0.0], np.asarray(primitive.rgb, float)])
        normals = np.repeat(R[:, 2][None], 2, axis=0)
        points = np.repeat(t[None], 2, axis=0)
        return shade(self.look, rgb, normals, points).astype(np.float32)


def _pyramid(image: np.ndarray) -> list[np.ndarray]:
    """Halved by area averaging while the sides stay even (so that every level covers the
    plane exactly: `cv2.pyrDown` would shift each level by a quarter of its texel)."""
    levels = [image]
    while min(levels[-1].shape) >= 16 and all(n % 2 == 0 for n in levels[-1].shape):
        h, w = levels[-1].shape
        levels.append(cv2.resize(levels[-1], (w // 2, h // 2), interpolation=cv2.INTER_AREA))
    return levels
