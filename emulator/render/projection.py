"""The true lens: plumb_bob projection (identical to OpenCV's) and view-volume clipping.

The plumb_bob polynomial is only a lens model inside the field of view: far outside it
(or beyond the radius where ``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` stops growing) points
fold back into the image. Polygons are therefore clipped, in the camera frame, to a *safe*
view volume a little wider than the image (and to the near plane), and polygons wholly
outside the *visible* volume are dropped before any projection.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from protocol.cameras import CameraCalibration

from .geometry import Polygons

NEAR_M = 0.05  # near clipping plane, camera z
VISIBLE_MARGIN = 0.02  # visible volume: the image's ray box + 2 % of its size on each side
SAFE_MARGIN = 0.25  # clip volume: + 25 % on each side, so clipped edges fall off-image
FOLD_FRACTION = 0.97  # stay this far inside the distortion's fold radius
BORDER_STEP_PX = 4.0
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)


def fold_radius(dist: np.ndarray) -> float:
    """The normalised radius where the radial distortion stops growing (inf if never)."""
    k1, k2, _, _, k3 = dist
    # d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3, s = r^2
    roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]) if any((k1, k2, k3)) else []
    s = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0.0]
    return math.sqrt(min(s)) if s else math.inf


class Lens:
    """One calibrated camera's projection and view volumes (camera frame, m)."""

    def __init__(self, calibration: CameraCalibration) -> None:
        self.width, self.height = calibration.width, calibration.height
        self.K = calibration.K()
        self.dist = calibration.dist()
        self.fold = fold_radius(self.dist)
        xmin, xmax, ymin, ymax = self._image_box()
        pad_x, pad_y = VISIBLE_MARGIN * (xmax - xmin), VISIBLE_MARGIN * (ymax - ymin)
        self.visible = (xmin - pad_x, xmax + pad_x, ymin - pad_y, ymax + pad_y)
        grow = SAFE_MARGIN / VISIBLE_MARGIN
        gx, gy = grow * pad_x, grow * pad_y
        safe = np.array([xmin - gx, xmax + gx, ymin - gy, ymax + gy])
        corner = max(math.hypot(x, y) for x in safe[:2] for y in safe[2:])
        if corner > FOLD_FRACTION * self.fold:  # shrink about the axis, never inside visible
            s = safe * FOLD_FRACTION * self.fold / corner
            v = self.visible
            safe = np.array([min(s[0], v[0]), max(s[1], v[1]), min(s[2], v[2]), max(s[3], v[3])])
        self.safe = tuple(float(s) for s in safe)

    def _image_box(self) -> tuple[float, float, float, float]:
        """Bounds of the normalised undistorted coordinates of the image's outer border."""
        w, h = self.width - 0.5, self.height - 0.5  # pixel centres are integers
        xs = np.linspace(-0.5, w, max(2, int(self.width / BORDER_STEP_PX)))
        ys = np.linspace(-0.5, h, max(2, int(self.height / BORDER_STEP_PX)))
        border = np.concatenate(
            [
                np.column_stack([xs, np.full_like(xs, -0.5)]),
                np.column_stack([xs, np.full_like(xs, h)]),
                np.column_stack([np.full_like(ys, -0.5), ys]),
                np.column_stack([np.full_like(ys, w), ys]),
            ]
        )
        n = self.normalise(border)
        (xmin, ymin), (xmax, ymax) = n.min(axis=0), n.max(axis=0)
        return float(xmin), float(xmax), float(ymin), float(ymax)

    def normalise(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> undistorted normalised coordinates (N, 2) (x/z, y/z)."""
        src = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        out = cv2.undistortPoints(src, self.K, self.dist, criteria=UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3), z > 0, m -> pixels (N, 2), as cv2.projectPoints."""
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        k1, k2, p1, p2, k3 = self.dist
        z = points[:, 2]
        x = points[:, 0] / z
        y = points[:, 1] / z
        xy = x * y
        x2, y2 = x * x, y * y
        r2 = x2 + y2
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        u = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
        v = y * radial + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
        return np.column_stack([fx * u + cx, fy * v + cy])

    def rays(self, step_px: int = 8) -> np.ndarray:
        """Unit viewing directions of every pixel (H, W, 3), camera frame (coarse + resized)."""
        gw, gh = -(-self.width // step_px), -(-self.height // step_px)
        # Samples at the centres of step x step blocks, where cv2.resize puts them.
        gx = (np.arange(gw) + 0.5) * step_px - 0.5
        gy = (np.arange(gh) + 0.5) * step_px - 0.5
        grid = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
        n = self.normalise(grid)
        d = np.column_stack([n, np.ones(len(n))]).reshape(gh, gw, 3).astype(np.float32)
        full = cv2.resize(d, (gw * step_px, gh * step_px), interpolation=cv2.INTER_LINEAR)
        full = full[: self.height, : self.width]
        return full / np.linalg.norm(full, axis=2, keepdims=True)

    def planes(self, box: tuple[float, float, float, float]) -> np.ndarray:
        """The near plane and the four sides of a view box as (5, 4) [a, b, c, d]: inside >= 0."""
        xmin, xmax, ymin, ymax = box
        return np.array(
            [
                [0.0, 0.0, 1.0, -NEAR_M],
                [1.0, 0.0, -xmin, 0.0],
                [-1.0, 0.0, xmax, 0.0],
                [0.0, 1.0, -ymin, 0.0],
                [0.0, -1.0, ymax, 0.0],
            ]
        )


def _clip(polygon: list[list[float]], plane: list[float]) -> list[list[float]]:
    """Sutherland-Hodgman against one plane; plain Python is faster than numpy at n ~ 4."""
    a, b, c, d = plane
    out = []
    prev = polygon[-1]
    dp = a * prev[0] + b * prev[1] + c * prev[2] + d
    for cur in polygon:
        dc = a * cur[0] + b * cur[1] + c * cur[2] + d
        if (dc >= 0.0) != (dp >= 0.0):
            t = dp / (dp - dc)
            out.append([p + t * (q - p) for p, q in zip(prev, cur, strict=True)])
        if dc >= 0.0:
            out.append(cur)
        prev, dp = cur, dc
    return out


def clip_to_view(polygons: Polygons, lens: Lens) -> Polygons:
    """Drop polygons outside the visible volume; clip those leaving the safe volume."""
    if polygons.count == 0:
        return polygons
    starts = polygons.offsets[:-1]
    visible = lens.planes(lens.visible)
    outside = polygons.vertices @ visible[:, :3].T + visible[:, 3] < 0.0
    hidden = np.logical_and.reduceat(outside, starts, axis=0).any(axis=1)
    polygons = polygons.select(~hidden)
    if polygons.count == 0:
        return polygons
    safe = lens.planes(lens.safe)
    leaving = polygons.vertices @ safe[:, :3].T + safe[:, 3] < 0.0
    crossing = np.logical_or.reduceat(leaving, polygons.offsets[:-1], axis=0)
    to_clip = np.flatnonzero(crossing.any(axis=1))
    if len(to_clip) == 0:
        return polygons
    keep = ~crossing.any(axis=1)
    sizes = polygons.sizes()
    clipped, owners = [], []
    for i in to_clip.tolist():
        polygon = polygons.vertices[polygons.offsets[i] : polygons.offsets[i + 1]].tolist()
        for plane in safe[crossing[i]].tolist():
            polygon = _clip(polygon, plane)
            if len(polygon) < 3:
                break
        if len(polygon) >= 3:
            clipped.append(polygon)
            owners.append(i)
    kept = polygons.vertices[np.repeat(keep, sizes)]
    new = np.array([v for p in clipped for v in p]).reshape(-1, 3)
    return polygons.rebuild(
        np.concatenate([kept, new]),
        np.concatenate([sizes[keep], [len(p) for p in clipped]]).astype(np.int64),
        np.concatenate([np.flatnonzero(keep), owners]).astype(np.int64),
    )
