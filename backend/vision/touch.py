"""Touch-based 6-DOF pose estimation (paper Sec. 3.2, eqs. 1-4); the goal (eqs. 5-6) in `goal`.

The operator taps three points in each of two images: T, the centre of the gripping
position; X, a point on the object's approach axis; Y, a point on its normal axis. X (and
Y) need not be the same physical point in both images: only the line through T matters.

All 3-vector arithmetic is done on Python floats: for one estimate it is several times
faster than numpy on (3,) arrays, and the estimate runs on request from the operator page.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from ._vec import Vec, add, cross, dot, norm, scale, sub, unit
from .camera import UNDISTORT_CRITERIA, Camera
from .errors import DegenerateTaps
from .goal import goal_pose, offset_length
from .sign import axis_evidence_px, paper_sign, robust_sign
from .taps import EstimationConfig, ImageTaps, PoseEstimate, Taps

DEFAULT_CONFIG = EstimationConfig()
BOTH_T = (("left", "t"), ("right", "t"))  # the taps to redo when the T rays do not meet

__all__ = [
    "DegenerateTaps",
    "EstimationConfig",
    "ImageTaps",
    "PoseEstimate",
    "Taps",
    "estimate_from_normalised",
    "estimate_pose",
    "goal_pose",
    "offset_length",
]


class _View(NamedTuple):
    """One camera's share of an estimate."""

    side: str
    camera: Camera
    normalised: list[list[float]]  # T, X, Y undistorted, on the camera's z = 1 plane
    rays: list[list[float]]  # T, X, Y unit directions, base frame (eq. 1)


def estimate_pose(
    left: Camera, right: Camera, taps: Taps, config: EstimationConfig | None = None
) -> PoseEstimate:
    """The object's pose from six taps (paper Sec. 3.2).

    1. The taps are undistorted, then turned into rays (eq. 1).
    2. T* is the midpoint of the common perpendicular of the two rays through T; its length
       is the ray gap.
    3. n_X is the direction of the intersection line of the planes (C_i, P_Ti, P_Xi),
       i = 1, 2; n_Y likewise with Y. When the planes of one axis meet below
       ``min_plane_angle_deg`` (the axis lies in the epipolar plane of T, e.g. an axis
       parallel to a horizontal stereo baseline) and ``recover_weak_axis`` is set, that axis
       is taken as the direction in its (common) plane orthogonal to the other axis: eq. 3
       taken to its limit, exact for consistent taps. Refused when both axes are weak.
    4. Sign (eq. 2, see `sign`). "paper": camera 1 only, exactly eq. 2; the flag is set when
       camera 1's evidence is below ``min_sign_evidence_px`` or the robust vote disagrees.
       "robust": in each camera the axis at T* is projected into the undistorted image and
       compared with the tap direction X_i - T_i; each camera votes with the sign of the
       agreement weighted by its evidence, the image length (px) of 5 cm of the axis. The
       taps are refused when neither camera has ``min_sign_evidence_px`` of evidence, or
       both have and disagree; otherwise the vote decides and the flag is False.
    5. Eq. 3: the axis whose two planes meet at the larger angle is kept; the other is
       made orthogonal to it and renormalised. 6. Eq. 4: R = [n_X'', n_Y'', n_X'' x n_Y''].

    Raises `DegenerateTaps` for non-finite taps, taps outside their image, X or Y closer
    than ``min_tap_separation_px`` to T, rays through T nearly parallel, T* behind a camera,
    a ray gap above ``max_ray_gap_m``, nearly parallel planes (for both axes, or for one
    that cannot be recovered), an undecidable sign (robust rule) and axes closer than
    ``min_axis_angle_deg``. The inputs are never modified.
    """
    config = DEFAULT_CONFIG if config is None else config
    return _estimate(*_views(left, right, taps, config), config)


def estimate_from_normalised(
    left: Camera, right: Camera, points: list[list[float]], config: EstimationConfig | None = None
) -> PoseEstimate:
    """`estimate_pose` from taps already undistorted: ``points`` are T, X, Y of the left
    image, then of the right, each ``[x, y]`` on its camera's z = 1 plane.

    The pixel checks are left out (they belong to the taps); every later refusal stands.
    `uncertainty` differentiates the estimator through this function.
    """
    config = DEFAULT_CONFIG if config is None else config
    return _estimate(_view("left", left, points[:3]), _view("right", right, points[3:]), config)


def _estimate(v1: _View, v2: _View, config: EstimationConfig) -> PoseEstimate:
    """Steps 2-6 of `estimate_pose`, from the two views' rays."""
    t_star, gap = _nearest_point(v1, v2, config)
    n_x, n_y, angle_x, angle_y = _axes(v1, v2, config)
    n_x, ambiguous_x = _signed(n_x, t_star, v1, v2, 1, "X", "approach", config)
    n_y, ambiguous_y = _signed(n_y, t_star, v1, v2, 2, "Y", "normal", config)
    cos_xy = dot(n_x, n_y)
    if abs(cos_xy) > math.cos(math.radians(config.min_axis_angle_deg)):
        apart_deg = math.degrees(math.acos(min(1.0, abs(cos_xy))))
        raise DegenerateTaps(
            f"the approach (X) and normal (Y) axes come out {apart_deg:.1f} deg apart, less "
            f"than {config.min_axis_angle_deg} deg: X and Y must mark two perpendicular axes "
            "of the object"
        )
    kept = "x" if angle_x >= angle_y else "y"  # eq. 3
    if kept == "x":
        n_y = unit(sub(n_y, scale(n_x, cos_xy)))
    else:
        n_x = unit(sub(n_x, scale(n_y, cos_xy)))
    rotation = np.array([n_x, n_y, cross(n_x, n_y)]).T  # eq. 4
    return PoseEstimate(
        np.array(t_star), rotation, gap, angle_x, angle_y, kept, ambiguous_x, ambiguous_y
    )


def _views(
    left: Camera, right: Camera, taps: Taps, config: EstimationConfig
) -> tuple[_View, _View]:
    """Checks the taps, undistorts them (one cv2 call when the intrinsics agree), eq. 1."""
    pixels = _pixels("left", left, taps.left, config) + _pixels("right", right, taps.right, config)
    if left.intrinsics == right.intrinsics:
        src = np.array(pixels).reshape(6, 1, 2)
        points = cv2.undistortPoints(src, left.K, left.dist, criteria=UNDISTORT_CRITERIA)
        points = points.reshape(6, 2).tolist()
    else:
        points = left.undistort(pixels[:3]).tolist() + right.undistort(pixels[3:]).tolist()
    return _view("left", left, points[:3]), _view("right", right, points[3:])


def _view(side: str, camera: Camera, points: list[list[float]]) -> _View:
    r0, r1, r2 = camera.rows_R
    rays = [  # eq. 1: the direction R [x, y, 1]
        unit(
            [
                r0[0] * x + r0[1] * y + r0[2],
                r1[0] * x + r1[1] * y + r1[2],
                r2[0] * x + r2[1] * y + r2[2],
            ]
        )
        for x, y in points
    ]
    return _View(side, camera, points, rays)


def _pixels(
    side: str, camera: Camera, image_taps: ImageTaps, config: EstimationConfig
) -> list[tuple[float, float]]:
    """The three taps of one image as floats, checked: finite, in the image, apart."""
    try:
        t, x, y = image_taps
    except (TypeError, ValueError):
        raise DegenerateTaps(
            f"the {side} taps must be three (u, v) pixels T, X, Y, got {image_taps!r}"
        ) from None
    pixels = [
        _pixel(side, camera, "T", t),
        _pixel(side, camera, "X", x),
        _pixel(side, camera, "Y", y),
    ]
    (tu, tv), others = pixels[0], pixels[1:]
    for name, (u, v) in zip("XY", others, strict=True):
        separation = math.hypot(u - tu, v - tv)
        if separation < config.min_tap_separation_px:
            raise DegenerateTaps(
                f"{side} image: {name} is {separation:.1f} px from T, closer than "
                f"{config.min_tap_separation_px} px; {name} must lie visibly away from T "
                "along its axis",
                [(side, name.lower())],
            )
    return pixels


def _pixel(side: str, camera: Camera, name: str, tap: object) -> tuple[float, float]:
    try:
        u, v = (float(c) for c in tap)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise DegenerateTaps(
            f"{side} tap {name} must be a pair of numbers (u, v) in px, got {tap!r}",
            [(side, name.lower())],
        ) from None
    if not (math.isfinite(u) and math.isfinite(v)):
        raise DegenerateTaps(
            f"{side} tap {name} is not finite, got ({u}, {v}); taps must be finite pixel "
            "coordinates",
            [(side, name.lower())],
        )
    if not (-0.5 <= u <= camera.width - 0.5 and -0.5 <= v <= camera.height - 0.5):
        raise DegenerateTaps(
            f"{side} tap {name} at ({u:.1f}, {v:.1f}) px lies outside the {camera.width}x"
            f"{camera.height} image; allowed: u in [-0.5, {camera.width - 0.5}], "
            f"v in [-0.5, {camera.height - 0.5}]",
            [(side, name.lower())],
        )
    return u, v


def _nearest_point(v1: _View, v2: _View, config: EstimationConfig) -> tuple[Vec, float]:
    """T*: the midpoint of the common perpendicular of the rays through T, and its length."""
    c1, c2 = v1.camera.centre_xyz, v2.camera.centre_xyz
    d1, d2 = v1.rays[0], v2.rays[0]
    b = dot(d1, d2)
    sin_angle = math.sqrt(max(0.0, 1.0 - b * b))
    if sin_angle < math.sin(math.radians(config.min_ray_angle_deg)):
        angle_deg = math.degrees(math.asin(sin_angle))
        raise DegenerateTaps(
            f"the rays through the two T taps are nearly parallel ({angle_deg:.2f} deg, at "
            f"least {config.min_ray_angle_deg} deg needed): the cameras see T from almost the "
            "same direction, so its distance is undefined",
            BOTH_T,
        )
    w0 = sub(c1, c2)
    d, e = dot(d1, w0), dot(d2, w0)
    s, u = (b * e - d) / (1.0 - b * b), (e - b * d) / (1.0 - b * b)
    p1, p2 = add(c1, scale(d1, s)), add(c2, scale(d2, u))
    t_star = scale(add(p1, p2), 0.5)
    for view in (v1, v2):
        r0, r1, r2 = view.camera.rows_R  # depth: the component along the camera's z axis
        depth = dot(sub(t_star, view.camera.centre_xyz), (r0[2], r1[2], r2[2]))
        if depth <= 0.0:
            raise DegenerateTaps(
                f"the rays through the T taps meet behind the {view.side} camera (depth "
                f"{depth:.3f} m): the two T taps cannot mark the same point; tap T again",
                BOTH_T,
            )
    gap = norm(sub(p1, p2))
    if gap > config.max_ray_gap_m:
        raise DegenerateTaps(
            f"the rays through the two T taps miss each other by {gap * 1e3:.1f} mm (limit "
            f"{config.max_ray_gap_m * 1e3:.1f} mm): the T taps do not mark the same point; "
            "tap T again on the same feature in both images",
            BOTH_T,
        )
    return t_star, gap


class _Planes(NamedTuple):
    """The two cameras' planes (C_i, P_Ti, P_Ni) of one axis N."""

    line: list[float]  # their common line, not normalised (zero when they coincide)
    angle: float  # the angle between them, rad
    normal: list[float]  # their mean unit normal


def _planes(v1: _View, v2: _View, index: int) -> _Planes:
    m1 = unit(cross(v1.rays[0], v1.rays[index]))
    m2 = unit(cross(v2.rays[0], v2.rays[index]))
    line = cross(m1, m2)
    cos_angle = dot(m1, m2)
    mean = add(m1, m2) if cos_angle >= 0.0 else sub(m1, m2)
    return _Planes(line, math.atan2(norm(line), abs(cos_angle)), unit(mean))


def _axes(v1: _View, v2: _View, config: EstimationConfig) -> tuple[Vec, Vec, float, float]:
    """n_X, n_Y (unsigned, unit) from the plane intersections, and the plane angles, rad."""
    px, py = _planes(v1, v2, 1), _planes(v1, v2, 2)
    limit = math.radians(config.min_plane_angle_deg)
    weak_x, weak_y = px.angle < limit, py.angle < limit
    if weak_x and (weak_y or not config.recover_weak_axis):
        raise _parallel_planes("X", "approach", px.angle, py.angle if weak_y else None, config)
    if weak_y and not config.recover_weak_axis:
        raise _parallel_planes("Y", "normal", py.angle, None, config)
    if weak_x:
        n_y = unit(py.line)
        return _in_plane(px.normal, n_y, "approach (X)", "normal", config), n_y, px.angle, py.angle
    n_x = unit(px.line)
    if weak_y:
        return n_x, _in_plane(py.normal, n_x, "normal (Y)", "approach", config), px.angle, py.angle
    return n_x, unit(py.line), px.angle, py.angle


def _in_plane(normal: Vec, other: Vec, name: str, other_axis: str, config: EstimationConfig) -> Vec:
    """The direction in the plane of ``normal`` orthogonal to the axis ``other``."""
    direction = cross(normal, other)
    if norm(direction) < math.sin(math.radians(config.min_plane_angle_deg)):
        raise DegenerateTaps(
            f"the {name} axis cannot be recovered: it lies in the plane through T and both "
            f"cameras, and the {other_axis} axis is nearly perpendicular to that plane, so "
            "any direction in it fits the taps; use another camera pair"
        )
    return unit(direction)


def _parallel_planes(
    name: str, axis: str, angle: float, other_angle: float | None, config: EstimationConfig
) -> DegenerateTaps:
    both = (
        "" if other_angle is None else f" (and those of Y at {math.degrees(other_angle):.2f} deg)"
    )
    return DegenerateTaps(
        f"the two planes through T and {name} meet at {math.degrees(angle):.2f} deg{both}, at "
        f"least {config.min_plane_angle_deg} deg needed: the {axis} axis lies almost in the "
        f"plane through T and both cameras, so the two views cannot fix it; tap {name} on "
        "another feature, or use another camera pair",
        [(side, name.lower()) for side in ("left", "right")],
    )


def _signed(
    n: Vec, t_star: Vec, v1: _View, v2: _View, index: int, name: str, axis: str, c: EstimationConfig
) -> tuple[Vec, bool]:
    """The axis with its direction fixed (eq. 2 or the robust vote), and the ambiguity flag."""
    votes = tuple(
        axis_evidence_px(v.camera, t_star, n, v.normalised[0], v.normalised[index])
        for v in (v1, v2)
    )
    if c.sign_rule == "paper":
        sign = paper_sign(v1.camera, n, v1.normalised[0], v1.normalised[index])
        ambiguous = abs(votes[0]) < c.min_sign_evidence_px or sign * (votes[0] + votes[1]) <= 0
        return scale(n, sign), ambiguous
    return scale(n, robust_sign(votes, c.min_sign_evidence_px, name, axis)), False
