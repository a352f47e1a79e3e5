"""What the page draws into the camera views, computed where the calibration lives.

The lens distortion bends lines, so the page receives curves as pixel polylines rather
than doing camera geometry itself: object and goal frames, the planned path, and the
epipolar curve that guides the second view's T tap.
"""

from __future__ import annotations

import numpy as np

from ..vision import Camera

AXIS_LENGTH_M = 0.1
EPIPOLAR_DEPTHS_M = np.geomspace(0.2, 6.0, 120)  # along the ray, from near the lens out
MAX_NORMALISED_RADIUS = 1.5  # beyond this the distortion polynomial folds back on itself


def project_points(camera: Camera, points: np.ndarray) -> list[tuple[float, float] | None]:
    """Distorted pixels of base-frame points (N, 3); None where a point cannot be drawn
    (behind the camera, or so far off-axis that the distortion model does not hold)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    local = camera.to_camera(points)
    pixels = camera.project(points)
    out: list[tuple[float, float] | None] = []
    for (x, y, z), (u, v) in zip(local, pixels, strict=True):
        drawable = z > 1e-3 and np.hypot(x / z, y / z) <= MAX_NORMALISED_RADIUS
        out.append((round(float(u), 2), round(float(v), 2)) if drawable else None)
    return out


def frame_pixels(camera: Camera, pose: np.ndarray) -> dict[str, tuple[float, float] | None]:
    """A 4x4 frame's origin and its axis tips, projected."""
    origin = pose[:3, 3]
    points = [origin, *(origin + AXIS_LENGTH_M * pose[:3, i] for i in range(3))]
    return dict(
        zip(("origin", "x", "y", "z"), project_points(camera, np.array(points)), strict=True)
    )


def epipolar_curve(source: Camera, other: Camera, pixel: tuple[float, float]) -> list:
    """The other view's image of the ray through ``pixel`` of ``source``: where the same
    physical point must lie there (a curve, with the lens distortion)."""
    origin, direction = source.ray(pixel)
    points = origin + EPIPOLAR_DEPTHS_M[:, None] * direction
    return [p for p in project_points(other, points) if p is not None and other.in_image(p)]
