"""What the page draws into the camera views, computed where the calibration lives.

The lens distortion bends lines, so the page receives curves as pixel polylines rather
than doing camera geometry itself: object and goal frames, the estimate's uncertainty (the
95 % position ellipsoid and the axes' 95 % cones), the planned path, and the epipolar
curve that guides the second view's T tap.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..vision import Camera
from ..vision.uncertainty import CHI2_3_95

AXIS_LENGTH_M = 0.1
OUTLINE_POINTS = 48  # around the ellipsoid's outline
RIM_POINTS = 32  # around a cone's rim
PROJECTION_STEP_M = 1e-3  # for the projection's derivative at the ellipsoid's centre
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


def ellipsoid_outline(
    camera: Camera, centre: np.ndarray, covariance: np.ndarray, scale2: float = CHI2_3_95
) -> list[tuple[float, float]] | None:
    """The outline of the image of the ellipsoid ``(x - c)^T cov^-1 (x - c) <= scale2``
    (by default the 95 % one of a 3-D Gaussian), a closed polyline, px; None when it
    cannot be drawn.

    The points of the outline are images of points on the ellipsoid: with J the
    projection's derivative at the centre and S = J cov J^T, the ellipsoid's points that
    project onto the edge of its image are ``c + cov J^T S^-1 y`` for y on the image
    ellipse ``y^T S^-1 y = scale2``; each is projected with the lens distortion.
    """
    centre = np.asarray(centre, dtype=float)
    covariance = np.asarray(covariance, dtype=float)
    if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(covariance))):
        return None
    steps = np.vstack([np.eye(3), -np.eye(3)]) * PROJECTION_STEP_M
    pixels = camera.project(centre + steps)
    J = (pixels[:3] - pixels[3:]).T / (2 * PROJECTION_STEP_M)  # 2x3, px/m
    S = J @ covariance @ J.T
    variances, directions = np.linalg.eigh(S)
    if not (np.all(np.isfinite(variances)) and variances[0] > 0.0):
        return None
    angles = np.linspace(0.0, 2 * math.pi, OUTLINE_POINTS + 1)
    y = (
        math.sqrt(scale2)
        * (directions * np.sqrt(variances))
        @ np.vstack([np.cos(angles), np.sin(angles)])
    )
    points = centre + (covariance @ J.T @ np.linalg.solve(S, y)).T
    outline = project_points(camera, points)
    return None if any(p is None for p in outline) else outline


def cone_outline(
    camera: Camera, apex: np.ndarray, axis: np.ndarray, half_angle_rad: float
) -> list[tuple[float, float]] | None:
    """The image of the cone around ``axis`` at ``apex`` with that half-angle (up to 90
    deg), AXIS_LENGTH_M long like a drawn axis: the convex hull of the projected apex and
    rim, px; None when it cannot be drawn."""
    if not math.isfinite(half_angle_rad):
        return None
    angle = min(max(half_angle_rad, 0.0), math.pi / 2)
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    across = np.cross(axis, np.eye(3)[int(np.argmin(np.abs(axis)))])
    across /= np.linalg.norm(across)
    around = np.cross(axis, across)
    phi = np.linspace(0.0, 2 * math.pi, RIM_POINTS, endpoint=False)[:, None]
    rim = apex + AXIS_LENGTH_M * (
        math.cos(angle) * axis + math.sin(angle) * (np.cos(phi) * across + np.sin(phi) * around)
    )
    pixels = project_points(camera, np.vstack([apex, rim]))
    if any(p is None for p in pixels):
        return None
    hull = cv2.convexHull(np.array(pixels, dtype=np.float32)).reshape(-1, 2)
    return [(round(float(u), 2), round(float(v), 2)) for u, v in hull]


def epipolar_curve(source: Camera, other: Camera, pixel: tuple[float, float]) -> list:
    """The other view's image of the ray through ``pixel`` of ``source``: where the same
    physical point must lie there (a curve, with the lens distortion)."""
    origin, direction = source.ray(pixel)
    points = origin + EPIPOLAR_DEPTHS_M[:, None] * direction
    return [p for p in project_points(other, points) if p is not None and other.in_image(p)]
