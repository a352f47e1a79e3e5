"""The estimate the backend trusts: refined over all the taps, from more than one start
where the plain estimate is unsure, and refused where the taps do not single out one pose.

`refine.fit` settles in the minimum nearest its start. From the plain estimate that is
the right one where the plain estimate is sure; where it is not (an axis from two planes
meeting at an unsure angle, or a wide bound: `uncertainty.refusal`), the plain axis may
be tens of degrees off, and the nearest minimum need not be the best. The fit is then
also started from the plain rotation turned about its X and about its Y axis by
``TURNS_DEG``, and the fits are compared:

- a fit whose axes point away from where X or Y were tapped (the point-to-line residuals
  do not see an axis's sign; the taps' sides do), or that puts a tap where no point of
  its axis beyond T can be seen (past the axis's vanishing point), is dropped;
- the best fit is refused as ambiguous when another one fits the taps about as well (its
  chi-square within ``SAME_FIT_CHI2``) with an axis further from it than its own 95 %
  bound: the taps cannot tell the two apart;
- the best fit is refused when it does not fit the taps at all (its chi-square above the
  ``MISFIT_P`` quantile for its degrees of freedom): X and Y not on perpendicular axes,
  or the two T taps on different points;
- then the refusals of `uncertainty.refusal` on the fit's own covariance: an axis's
  direction the noise could flip, a 95 % bound wider than ``max_rotation_bound_deg``.

The plain estimate's refusals of the taps themselves stand (`estimate_pose`), and so does
its sign check: a tap too near T along its axis leaves the direction open whatever the fit.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from .camera import Camera
from .errors import SIDES, DegenerateTaps
from .refine import fit, residuals, view_taps
from .taps import DEFAULT_CONFIG, EstimationConfig, PoseEstimate, PoseUncertainty, Taps
from .touch import estimate_pose
from .uncertainty import (
    AXIS_NAMES,
    _ambiguous_sign,
    checked_estimate,
    pose_uncertainty,
    refusal,
)

TURNS_DEG = (-60.0, -30.0, 30.0, 60.0)  # the further starts, about the plain X and Y
SAME_FIT_CHI2 = 6.63  # chi-square with 1 dof, 99 %: fits this close fit the taps equally well
MIN_APART_DEG = 5.0  # fits closer than this are one (the fit's tolerance, a tight bound)
MISFIT_P = 0.999  # a fit worse than this quantile of its chi-square does not fit the taps


def checked_pose(
    left: Camera, right: Camera, taps: Taps, config: EstimationConfig | None = None
) -> PoseEstimate:
    """The backend's estimate: `checked_refined`, or the plain `checked_estimate` where
    ``config.refine`` is off."""
    config = DEFAULT_CONFIG if config is None else config
    return (checked_refined if config.refine else checked_estimate)(left, right, taps, config)


def checked_refined(
    left: Camera,
    right: Camera,
    taps: Taps,
    config: EstimationConfig | None = None,
    initial: PoseEstimate | None = None,
    plain: PoseUncertainty | None = None,
) -> PoseEstimate:
    """The refined estimate with its uncertainty, refused (`DegenerateTaps`) where the taps
    do not single out one trustworthy pose (see the module). ``initial`` and ``plain``:
    the plain estimate and its uncertainty, computed when not given."""
    config = DEFAULT_CONFIG if config is None else config
    initial = estimate_pose(left, right, taps, config) if initial is None else initial
    plain = pose_uncertainty(left, right, taps, config) if plain is None else plain
    if (problem := _ambiguous_sign(plain, config)) is not None:
        raise problem
    views = view_taps(left, right, taps)
    starts = [initial.rotation]
    if refusal(plain, config) is not None:
        starts += [_turned(initial.rotation, axis, deg) for axis in (0, 1) for deg in TURNS_DEG]
    fits = []
    for rotation in starts:
        estimate, cost = fit(views, replace(initial, rotation=rotation), config)
        if _keeps_sides(estimate.uncertainty, config) and _reachable(views, estimate, config):
            fits.append((cost, estimate))
    if not fits:
        raise DegenerateTaps(
            "no orientation fits the taps with X and Y where they were tapped (each on its "
            "side of T, and no further from it than its axis reaches in each view): X and Y "
            "must mark two perpendicular axes of the object; tap them again, clearly away "
            "from T along their axes",
            [(side, key) for side in SIDES for key in "xy"],
        )
    fits.sort(key=lambda f: f[0])
    cost, best = fits[0]
    _check_unique(best, fits[1:], cost)
    _check_fit(views, best, cost)
    if (problem := refusal(best.uncertainty, config)) is not None:
        raise problem
    return best


def _keeps_sides(u: PoseUncertainty, config: EstimationConfig) -> bool:
    """Each of X and Y points, in some view that sees it, towards its tap from T, and in
    no view clearly away from it: a view too close to end-on to vote still vetoes a fit
    whose axis its tap lies well behind (further than the sign check's margin)."""
    need = config.min_sign_margin_sigma * math.sqrt(2.0) * u.tap_sigma_px
    for margins, evidence in zip(u.sign_margin_px, u.sign_evidence_px, strict=True):
        seen = config.min_sign_evidence_px
        voting = [m for m, e in zip(margins, evidence, strict=True) if e >= seen]
        if not voting or max(voting) <= 0.0 or min(margins) <= -need:
            return False
    return True


def _reachable(views, estimate: PoseEstimate, config: EstimationConfig) -> bool:
    """Every axis tap lies where some point of its axis beyond T can be seen. An axis
    leaving the camera ends in the image at its vanishing point: a tap further from T
    along the line than that point (by more than the sign check's margin) cannot be on
    it. (The line residuals do not see this; a fit with an axis nearly end-on in a view,
    far off the truth, can otherwise explain a tap tens of pixels away.)"""
    need = config.min_sign_margin_sigma * math.sqrt(2.0) * estimate.uncertainty.tap_sigma_px
    for view in views:
        camera = view.camera
        q = camera.R.T @ (estimate.position - camera.centre)
        origin = q[:2] / q[2]
        px_per_unit = float(np.mean(np.linalg.norm(view.t_weight, axis=0)))
        for axis, tap in zip(view.line_axes, view.line_taps, strict=True):
            d = camera.R.T @ estimate.rotation[:, axis]
            if d[2] <= 0.0:
                continue  # towards the camera: its image runs out of the picture
            to_vanishing = d[:2] / d[2] - origin
            reach = float(np.linalg.norm(to_vanishing))
            along = float((tap - origin) @ to_vanishing) / max(reach, 1e-12)
            if (along - reach) * px_per_unit > need:
                return False
    return True


def _check_unique(best: PoseEstimate, others: list[tuple[float, PoseEstimate]], cost: float):
    bounds = np.maximum(best.uncertainty.axis_95_rad, math.radians(MIN_APART_DEG))
    for other_cost, other in others:
        if other_cost - cost >= SAME_FIT_CHI2:
            return
        apart = axis_angles(other.rotation, best.rotation)
        if not np.any(apart > bounds):
            continue
        axis = int(np.argmax(apart[:2]))  # the tapped axis that differs more
        name = "XY"[axis]
        raise DegenerateTaps(
            f"two orientations fit the taps about equally well (chi-square {cost:.1f} and "
            f"{other_cost:.1f}), their {AXIS_NAMES[axis]} axes {math.degrees(apart[axis]):.0f} "
            f"deg apart: the views cannot tell them apart; tap {name} further from T along "
            f"its axis, on a feature where the axis is seen more side-on",
            [(side, name.lower()) for side in SIDES],
        )


def _check_fit(views, best: PoseEstimate, cost: float) -> None:
    weighted = residuals(views, best.position, best.rotation)
    dof = len(weighted) - 6
    limit = float(chi2.ppf(MISFIT_P, dof))
    if cost <= limit:
        return
    keys = [key for view in views for key in [view.keys[0], *view.keys]]  # T: two residuals
    side, key = keys[int(np.argmax(np.abs(weighted)))]
    raise DegenerateTaps(
        f"the taps do not fit one rigid frame (chi-square {cost:.0f} for {dof} degrees of "
        f"freedom, at most {limit:.0f} expected with taps good to "
        f"{best.uncertainty.tap_sigma_px:g} px): X and Y must mark two perpendicular axes "
        f"and both T the same point; {key.upper()} in the {side} view fits worst, tap it again",
        [(side, key)],
    )


def axis_angles(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The angle between each column of two rotations, rad."""
    cross = np.linalg.norm(np.cross(estimated.T, truth.T), axis=1)
    return np.arctan2(cross, np.sum(estimated * truth, axis=0))


def _turned(rotation: np.ndarray, axis: int, degrees: float) -> np.ndarray:
    """``rotation`` turned about its own column ``axis`` by ``degrees``."""
    turn = Rotation.from_rotvec(math.radians(degrees) * rotation[:, axis]).as_matrix()
    return turn @ rotation
