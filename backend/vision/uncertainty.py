"""The uncertainty of a touch estimate: the taps' noise carried through the estimator.

The noise model: each of the twelve tap coordinates is its true value plus independent
Gaussian noise of standard deviation sigma (``tap_sigma_px``, px of the raw image). Away
from its discrete choices (the axes' signs, the axis eq. 3 keeps, a recovered weak axis)
the estimator is a smooth function of the taps, so to first order its errors are Gaussian
with covariance ``sigma^2 J J^T``, J the estimator's Jacobian, found in two parts:

- d(undistorted tap)/d(pixel) for each tap, the inverse of OpenCV's projection Jacobian
  at its undistorted point;
- d(pose)/d(undistorted taps), by forward differences of the estimator itself
  (`estimate_from_normalised`) with its choices held: a step that would change one is
  taken backwards instead.

That costs some thirteen estimates, so `estimate_pose` never computes it: `checked_estimate`
(what the backend calls) does, and refuses the estimates the model says are unsafe
(`refusal`): an axis whose direction the noise could silently flip, and an axis whose 95 %
bound is wider than ``max_rotation_bound_deg``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import cv2
import numpy as np
from scipy.special import erf

from .camera import Camera
from .errors import SIDES, DegenerateTaps
from .sign import axis_margin_px
from .taps import DEFAULT_CONFIG, EstimationConfig, PoseEstimate, PoseUncertainty, Taps
from .touch import estimate_from_normalised, estimate_pose

CHI2_3_95 = 7.814727903251178  # P(chi-square with 3 dof <= this) = 0.95
STEP = 1e-6  # forward-difference step in normalised coordinates, ~5e-4 px at f = 520 px
TAPS = tuple((side, key) for side in SIDES for key in "txy")  # the Jacobian's column pairs
AXIS_NAMES = ("approach (X)", "normal (Y)", "third (Z = X x Y)")
TAP_NAMES = {"t": "T", "x": "X", "y": "Y"}


def checked_estimate(
    left: Camera, right: Camera, taps: Taps, config: EstimationConfig | None = None
) -> PoseEstimate:
    """`estimate_pose` with its uncertainty, refused (`DegenerateTaps`) where that says the
    estimate cannot be trusted (`refusal`)."""
    config = DEFAULT_CONFIG if config is None else config
    estimate = estimate_pose(left, right, taps, config)
    uncertainty = pose_uncertainty(left, right, taps, config)
    problem = refusal(uncertainty, config)
    if problem is not None:
        raise problem
    return replace(estimate, uncertainty=uncertainty)


def pose_uncertainty(
    left: Camera, right: Camera, taps: Taps, config: EstimationConfig | None = None
) -> PoseUncertainty:
    """The first-order uncertainty of ``estimate_pose(left, right, taps, config)`` under
    ``config.tap_sigma_px`` of noise on every tap coordinate; the taps must be valid (it
    does not check them again)."""
    config = DEFAULT_CONFIG if config is None else config
    points, d_points = _undistorted(left, right, taps)
    base = estimate_from_normalised(left, right, points, config)
    full = _pose_jacobian(left, right, points, base, config) @ d_points
    jacobian, angles = full[:6], full[6:]
    margins, evidence = [], []
    for index in (0, 1):  # the X and the Y axis
        n = base.rotation[:, index].tolist()
        pairs = [
            axis_margin_px(camera, base.position.tolist(), n, view[0], view[1 + index])
            for camera, view in ((left, points[:3]), (right, points[3:]))
        ]
        margins.append((pairs[0][0], pairs[1][0]))
        evidence.append((pairs[0][1], pairs[1][1]))
    plane_angles = (base.plane_angle_x_rad, base.plane_angle_y_rad)
    return summarise(
        jacobian, config.tap_sigma_px, tuple(margins), tuple(evidence), plane_angles, angles
    )


def summarise(
    jacobian: np.ndarray,
    sigma_px: float,
    margins: tuple = ((0.0, 0.0), (0.0, 0.0)),
    evidence: tuple = ((0.0, 0.0), (0.0, 0.0)),
    plane_angles: tuple[float, float] = (math.pi / 2, math.pi / 2),
    plane_angle_jacobian: np.ndarray | None = None,
) -> PoseUncertainty:
    """The covariances, the 95 % ellipsoid and the axes' 95 % bounds from a Jacobian."""
    jacobian = np.asarray(jacobian, dtype=float)
    d_angles = np.zeros((2, 12)) if plane_angle_jacobian is None else plane_angle_jacobian
    angle_sd = sigma_px * np.linalg.norm(d_angles, axis=1)
    if not np.all(np.isfinite(jacobian)):
        nan3, nan33 = np.full(3, np.nan), np.full((3, 3), np.nan)
        return PoseUncertainty(
            sigma_px,
            jacobian,
            nan33,
            nan33,
            nan3,
            nan33,
            nan3,
            margins,
            evidence,
            plane_angles,
            d_angles,
            angle_sd,
        )
    covariance = sigma_px**2 * jacobian @ jacobian.T
    position, rotation = covariance[:3, :3], covariance[3:, 3:]
    variances, directions = np.linalg.eigh(position)  # ascending
    semi_axes = np.sqrt(CHI2_3_95 * np.clip(variances[::-1], 0.0, None))
    bounds = np.array([axis_bound(rotation, i) for i in range(3)])
    return PoseUncertainty(
        sigma_px,
        jacobian,
        position,
        rotation,
        semi_axes,
        directions[:, ::-1].copy(),
        bounds,
        margins,
        evidence,
        plane_angles,
        d_angles,
        angle_sd,
    )


def axis_bound(rotation_cov: np.ndarray, axis: int, p: float = 0.95) -> float:
    """The angle (rad) object axis ``axis`` lies within with probability p, to first order.

    The axis's direction error is the part of the rotation vector across it, the two other
    components: a 2-D Gaussian, whose length's p-quantile is `radial_quantile` of its
    covariance's eigenvalues.
    """
    others = [i for i in range(3) if i != axis]
    block = rotation_cov[np.ix_(others, others)]
    smaller, larger = np.linalg.eigvalsh(block)
    return radial_quantile(max(larger, 0.0), max(smaller, 0.0), p)


def radial_quantile(larger: float, smaller: float, p: float = 0.95) -> float:
    """The p-quantile of |z| for z ~ N(0, diag(larger, smaller)), larger >= smaller >= 0."""
    if larger <= 0.0:
        return 0.0
    ratios, quantiles = _quantile_table(p)
    return math.sqrt(larger * float(np.interp(smaller / larger, ratios, quantiles)))


@functools.cache
def _quantile_table(p: float, size: int = 129) -> tuple[np.ndarray, np.ndarray]:
    """c(rho) with P(Z1^2 + rho Z2^2 <= c) = p for rho in [0, 1], Z1, Z2 ~ N(0, 1).

    P = integral over |z1| < sqrt(c) of phi(z1) erf(sqrt((c - z1^2) / (2 rho))); with
    z1 = sqrt(c) sin t the integrand is smooth, so Gauss-Legendre nodes on [-pi/2, pi/2]
    are exact to rounding. c is found by bisection between the chi-square quantiles
    with 1 and 2 degrees of freedom, which bound it.
    """
    ratios = np.linspace(0.0, 1.0, size)
    nodes, weights = np.polynomial.legendre.leggauss(96)
    t, w = nodes * (math.pi / 2), weights * (math.pi / 2)
    low = np.full(size, 0.0)
    high = np.full(size, -2.0 * math.log(1.0 - p) + 1.0)  # above the 2-dof quantile
    with np.errstate(divide="ignore"):
        inverse = np.where(ratios > 0.0, 1.0 / ratios, np.inf)
    for _ in range(60):
        c = (low + high) / 2
        root = np.sqrt(c)[:, None]
        z1 = root * np.sin(t)
        spread = np.sqrt(c[:, None] * inverse[:, None] / 2) * np.cos(t)
        density = np.exp(-(z1**2) / 2) / math.sqrt(2 * math.pi)
        cdf = (density * erf(spread) * root * np.cos(t)) @ w
        below = cdf < p
        low = np.where(below, c, low)
        high = np.where(below, high, c)
    return ratios, (low + high) / 2


def refusal(uncertainty: PoseUncertainty, config: EstimationConfig) -> DegenerateTaps | None:
    """Why the estimate cannot be trusted under its noise model, or None.

    - No silent flip: each of X and Y needs a view that votes on its direction (with
      ``min_sign_evidence_px`` of evidence; camera 1 alone under the paper's rule) where
      the tap lies at least ``min_sign_margin_sigma`` standard deviations of the offset's
      noise (sqrt(2) sigma) from T along the axis, on the side the estimate chose.
      Noise that flipped a view below that would then at worst make the views disagree,
      which is refused too.
    - No axis found from two planes whose angle the noise leaves unsure: where the
      planes meet at a small angle the axis's error grows as one over its sine, and the
      first order, taken at the noisy taps, no longer holds (its bound then falls short).
      The sine must be known to 1 / ``min_plane_angle_sigma`` of itself, i.e. tan(angle)
      at least that many standard deviations of the angle's noise (an axis recovered from
      the other, below ``min_plane_angle_deg``, is not found that way).
    - No axis whose 95 % bound exceeds ``max_rotation_bound_deg``.
    """
    return (
        _ambiguous_sign(uncertainty, config)
        or _unsure_planes(uncertainty, config)
        or _wide_bound(uncertainty, config)
    )


def _ambiguous_sign(u: PoseUncertainty, config: EstimationConfig) -> DegenerateTaps | None:
    need = config.min_sign_margin_sigma * math.sqrt(2.0) * u.tap_sigma_px
    for index, name in enumerate("XY"):
        margins, evidence = u.sign_margin_px[index], u.sign_evidence_px[index]
        voters = (0,) if config.sign_rule == "paper" else (0, 1)
        voting = [v for v in voters if evidence[v] >= config.min_sign_evidence_px]
        if any(margins[v] >= need for v in voting):
            continue
        best = 0 if evidence[0] >= evidence[1] else 1  # the view seeing more of the axis
        sides = (SIDES[best], SIDES[1 - best])
        return DegenerateTaps(
            f"ambiguous direction of the {AXIS_NAMES[index]} axis: {name} lies "
            f"{margins[0]:.1f} px from T along the axis in the left view and "
            f"{margins[1]:.1f} px in the right, and a view that sees the axis needs "
            f"{need:.1f} px ({config.min_sign_margin_sigma:g} sigma of that offset with taps "
            f"good to {u.tap_sigma_px:g} px) to tell which way it points: tap {name} further "
            f"from T along the axis in the {sides[0]} view, where the axis is seen more "
            f"side-on, or in the {sides[1]} view",
            [(side, name.lower()) for side in sides],
        )
    return None


def _unsure_planes(u: PoseUncertainty, config: EstimationConfig) -> DegenerateTaps | None:
    recovered = math.radians(config.min_plane_angle_deg)
    for index, name in enumerate("XY"):
        angle, sd = u.plane_angles_rad[index], float(u.plane_angle_sd_rad[index])
        # The axis's error goes as 1 / sin(angle): what must be sure is that sine, whose
        # relative noise is sd / tan(angle) (a wide angle may be unsure and harmless).
        if angle < recovered or math.tan(angle) >= config.min_plane_angle_sigma * sd:
            continue
        side, key, share = _dominant(u.plane_angle_jacobian[index])
        advice = (
            f"tap T again there, and {name} further from it"
            if key == "t"
            else f"tap {name} further from T along its axis there"
        )
        return DegenerateTaps(
            f"the two views' planes through T and {name} meet at {math.degrees(angle):.1f} "
            f"deg, uncertain by {math.degrees(sd):.1f} deg with taps good to "
            f"{u.tap_sigma_px:g} px (its tangent must be {config.min_plane_angle_sigma:g} "
            f"times that): the views fix the {AXIS_NAMES[index]} axis too loosely to bound "
            f"its error; {share:.0%} of that comes from {TAP_NAMES[key]} in the {side} view: "
            f"{advice}, or tap {name} on a feature where the axis is seen more side-on",
            [(side, key)],
        )
    return None


def _wide_bound(u: PoseUncertainty, config: EstimationConfig) -> DegenerateTaps | None:
    bounds = np.degrees(u.axis_95_rad)
    if not np.all(np.isfinite(bounds)):
        return DegenerateTaps(
            "the estimate's uncertainty cannot be judged: the taps sit on the edge of one of "
            "the estimator's choices (an axis's sign, or which axis is kept); move a tap by "
            "a pixel"
        )
    axis = int(np.argmax(bounds))
    if bounds[axis] <= config.max_rotation_bound_deg:
        return None
    side, key, share = dominant_tap(u, axis)
    tap = TAP_NAMES[key]
    advice = (
        f"tap T again in the {side} view, and X and Y further from it"
        if key == "t"
        else f"tap {tap} further from T along its axis in the {side} view"
    )
    return DegenerateTaps(
        f"the {AXIS_NAMES[axis]} axis is uncertain to {bounds[axis]:.0f} deg (95 %, taps "
        f"good to {u.tap_sigma_px:g} px), more than the {config.max_rotation_bound_deg:g} deg "
        f"allowed; {share:.0%} of it comes from {tap} in the {side} view: {advice}, or on a "
        "feature where the axis is seen more side-on",
        [(side, key)],
    )


def dominant_tap(u: PoseUncertainty, axis: int) -> tuple[str, str, float]:
    """The tap that adds most to the variance of ``axis``'s direction error along its
    widest direction: (side, key, its share of that variance)."""
    others = [i for i in range(3) if i != axis]
    _, vectors = np.linalg.eigh(u.rotation_cov_rad2[np.ix_(others, others)])
    return _dominant(vectors[:, -1] @ u.jacobian[[3 + i for i in others]], u.tap_keys)


def _dominant(gradient: np.ndarray, keys: tuple = ()) -> tuple[str, str, float]:
    """The tap whose coordinates add most to the variance of a quantity with this
    gradient (12, or two per tap of ``keys``): (side, key, its share). Taps on the same
    axis in the same view count together."""
    keys = tuple(keys) or TAPS
    per_pair = (np.asarray(gradient) ** 2).reshape(-1, 2).sum(axis=1)
    per_tap = {key: 0.0 for key in TAPS}
    for key, value in zip(keys, per_pair.tolist(), strict=True):
        per_tap[key] += value
    (side, key), value = max(per_tap.items(), key=lambda item: item[1])
    return side, key, float(value / sum(per_tap.values()))


def _undistorted(left: Camera, right: Camera, taps: Taps) -> tuple[list[list[float]], np.ndarray]:
    """The taps undistorted (as `estimate_pose` does) and d(undistorted)/d(pixel), 12x12."""
    points: list[list[float]] = []
    d_points = np.zeros((12, 12))
    for index, (camera, image) in enumerate(((left, taps.left), (right, taps.right))):
        pixels = np.array([[float(c) for c in tap] for tap in image])
        normalised = camera.undistort(pixels)
        points += normalised.tolist()
        # projectPoints of (x, y, 1) with no rotation or translation: its Jacobian with
        # respect to the translation is d(pixel)/d(point), whose x, y columns invert to
        # d(undistorted)/d(pixel).
        on_plane = np.hstack([normalised, np.ones((3, 1))]).reshape(-1, 1, 3)
        _, d_project = cv2.projectPoints(on_plane, np.zeros(3), np.zeros(3), camera.K, camera.dist)
        for i in range(3):
            rows = slice(6 * index + 2 * i, 6 * index + 2 * i + 2)
            d_points[rows, rows] = np.linalg.inv(d_project[2 * i : 2 * i + 2, 3:5])
    return points, d_points


def _pose_jacobian(
    left: Camera,
    right: Camera,
    points: list[list[float]],
    base: PoseEstimate,
    config: EstimationConfig,
) -> np.ndarray:
    """d[T*, dtheta, plane angles]/d[undistorted taps] (8x12) by forward differences,
    the estimator's choices held."""
    limit = math.radians(config.min_plane_angle_deg)
    columns = []
    for k in range(12):
        column = np.full(8, np.nan)
        for step in (STEP, -STEP):
            moved = [list(p) for p in points]
            moved[k // 2][k % 2] += step
            try:
                other = estimate_from_normalised(left, right, moved, config)
            except DegenerateTaps:
                continue  # a limit lies within the step: the other side is clear of it
            if _same_choices(base, other, limit):
                column = _difference(base, other) / step
                break
        columns.append(column)
    return np.column_stack(columns)


def _same_choices(a: PoseEstimate, b: PoseEstimate, limit: float) -> bool:
    return (
        a.kept == b.kept
        and (a.plane_angle_x_rad < limit) == (b.plane_angle_x_rad < limit)
        and (a.plane_angle_y_rad < limit) == (b.plane_angle_y_rad < limit)
        and float(a.rotation[:, 0] @ b.rotation[:, 0]) > 0.0
        and float(a.rotation[:, 1] @ b.rotation[:, 1]) > 0.0
    )


def _difference(a: PoseEstimate, b: PoseEstimate) -> np.ndarray:
    """[T*_b - T*_a, dtheta, the plane angles' change] with R_b = R_a exp([dtheta]x),
    dtheta to first order."""
    m = a.rotation.T @ b.rotation
    dtheta = 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    angles = (b.plane_angle_x_rad - a.plane_angle_x_rad, b.plane_angle_y_rad - a.plane_angle_y_rad)
    return np.concatenate([b.position - a.position, dtheta, angles])
