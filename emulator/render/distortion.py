"""The lens as an image warp: a pinhole view a little wider than the camera's, then a
precomputed `cv2.remap` that applies the calibrated plumb_bob distortion.

For every pixel (u, v) of the real camera, the map holds where its ray falls in the
pinhole image: the pixel is undistorted once (`cv2.undistortPoints`, iterated to 1e-12 of a
normalised unit) into its ray (x/z, y/z), and the ray is projected with the pinhole's own
intrinsics. The pinhole's focal lengths are the camera's, so it samples the image centre
one to one; its extent is the bounding box of all those rays plus a margin, so that the
distorted image never reads outside it. Points beyond the distortion's fold radius never
enter: the pinhole covers only the rays of real pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from protocol.cameras import CameraCalibration

PAD_PX = 12  # pinhole margin: bilinear taps and the largest marine-snow halo stay inside
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
MAP_CHECK_PX = 1e-3  # the map's rays must project back onto their pixels this closely


@dataclass(frozen=True)
class Pinhole:
    """An ideal camera (no distortion): size px, focal lengths and principal point, px.

    Pixel centres are at integer coordinates (OpenCV's convention) and row 0 is the top.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def projection(self, near_m: float, far_m: float) -> np.ndarray:
        """The 4x4 clip-space projection of camera-frame points (x right, y down, z ahead).

        Window coordinates come out as (u + 0.5, v + 0.5): GL's pixel centres are at
        half-integers, and image row v is GL's row v, so a read-back is top row first.
        """
        w, h = self.width, self.height
        P = np.zeros((4, 4))
        P[0, 0] = 2.0 * self.fx / w
        P[0, 2] = 2.0 * (self.cx + 0.5) / w - 1.0
        P[1, 1] = 2.0 * self.fy / h
        P[1, 2] = 2.0 * (self.cy + 0.5) / h - 1.0
        P[2, 2] = (far_m + near_m) / (far_m - near_m)
        P[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
        P[3, 2] = 1.0  # w = z: what is behind the camera is clipped
        return P

    def scaled(self, factor: int) -> Pinhole:
        """The same view with ``factor`` times the pixels along each axis (supersampling):
        each block of ``factor`` x ``factor`` pixels covers one pixel of this one."""
        width, height = round(self.width * factor), round(self.height * factor)
        sx, sy = width / self.width, height / self.height
        return Pinhole(
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=sx * (self.cx + 0.5) - 0.5,
            cy=sy * (self.cy + 0.5) - 0.5,
        )

    def project(self, points: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3), z > 0, m -> pinhole pixels (N, 2)."""
        z = points[:, 2]
        return np.column_stack(
            [self.fx * points[:, 0] / z + self.cx, self.fy * points[:, 1] / z + self.cy]
        )


def pixel_rays(calibration: CameraCalibration) -> np.ndarray:
    """The undistorted normalised coordinates (x/z, y/z) of every pixel centre, (H, W, 2)."""
    w, h = calibration.width, calibration.height
    us, vs = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pixels = np.stack([us, vs], axis=-1).reshape(-1, 1, 2)
    K, dist = calibration.K(), calibration.dist()
    rays = cv2.undistortPoints(pixels, K, dist, criteria=UNDISTORT_CRITERIA)
    return rays.reshape(h, w, 2)


def reprojection_error(calibration: CameraCalibration, rays: np.ndarray) -> float:
    """Largest distance (px) between each pixel and `cv2.projectPoints` of its ray."""
    h, w = rays.shape[:2]
    points = np.concatenate([rays.reshape(-1, 2), np.ones((h * w, 1))], axis=1)
    uv, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), calibration.K(), calibration.dist())
    us, vs = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    grid = np.stack([us, vs], axis=-1).reshape(-1, 2)
    return float(np.abs(uv.reshape(-1, 2) - grid).max())


class DistortionMap:
    """The pinhole view of one calibrated camera and the remap onto its real image.

    ``supersample``: pinhole pixels per image pixel along each axis (an integer).
    """

    def __init__(
        self, calibration: CameraCalibration, pad_px: int = PAD_PX, supersample: int = 1
    ) -> None:
        rays = pixel_rays(calibration)
        error = reprojection_error(calibration, rays)
        if not error < MAP_CHECK_PX:  # e.g. a lens whose image reaches its own fold
            raise ValueError(
                f"the lens distortion cannot be inverted over the image (error {error:.3g} px)"
            )
        (xmin, ymin), (xmax, ymax) = rays.reshape(-1, 2).min(0), rays.reshape(-1, 2).max(0)
        fx, fy = calibration.fx, calibration.fy
        self.pinhole = Pinhole(
            width=math.ceil(fx * (xmax - xmin)) + 1 + 2 * pad_px,
            height=math.ceil(fy * (ymax - ymin)) + 1 + 2 * pad_px,
            fx=fx,
            fy=fy,
            cx=pad_px - fx * xmin,
            cy=pad_px - fy * ymin,
        )
        self.pinhole = p = self.pinhole.scaled(supersample)
        self.map_x = (p.fx * rays[..., 0] + p.cx).astype(np.float32)
        self.map_y = (p.fy * rays[..., 1] + p.cy).astype(np.float32)
        # Fixed point (1/32 px) maps: the fast path of cv2.remap.
        self._map1, self._map2 = cv2.convertMaps(self.map_x, self.map_y, cv2.CV_16SC2)
        self.shape = (calibration.height, calibration.width)

    def apply(self, pinhole_image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The real camera's image (H, W, C) from the pinhole image, bilinear (on a
        supersampled pinhole, each pixel is then the mean of its 2 x 2 nearest samples)."""
        return cv2.remap(
            pinhole_image,
            self._map1,
            self._map2,
            cv2.INTER_LINEAR,
            dst=out,
            borderMode=cv2.BORDER_REPLICATE,
        )

    def apply_rect(self, pinhole_image: np.ndarray, rect: tuple[int, int, int, int]) -> np.ndarray:
        """`apply` for the image rectangle rows r0:r1, columns c0:c1 only (each pixel of the
        remap depends on its own map entry alone, so it is that part of `apply`'s result)."""
        r0, r1, c0, c1 = rect
        return cv2.remap(
            pinhole_image,
            self._map1[r0:r1, c0:c1],
            self._map2[r0:r1, c0:c1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
