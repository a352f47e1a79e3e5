"""The data of a touch estimate: the taps, the estimation limits and the estimated pose."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

SIGN_RULES = ("robust", "paper")


class ImageTaps(NamedTuple):
    """The three taps in one image, (u, v) px each, distorted image coordinates."""

    t: tuple[float, float]
    x: tuple[float, float]
    y: tuple[float, float]


class AxisTaps(NamedTuple):
    """Extra taps in one image beyond the three: more points on the X (approach) and on
    the Y (normal) axis, (u, v) px each. Only the refinement (`refine`) uses them: each is
    one more point-to-line residual."""

    x: tuple[tuple[float, float], ...] = ()
    y: tuple[tuple[float, float], ...] = ()


NO_EXTRA = AxisTaps()


@dataclass(frozen=True)
class Taps:
    """All six taps: ``left`` is the paper's camera 1, ``right`` camera 2; ``left_extra``
    and ``right_extra`` any further points tapped on the axes (`AxisTaps`, none by
    default), which `estimate_pose` ignores and `refine.refine_pose` fits."""

    left: ImageTaps
    right: ImageTaps
    left_extra: AxisTaps = NO_EXTRA
    right_extra: AxisTaps = NO_EXTRA


@dataclass(frozen=True)
class EstimationConfig:
    """Limits below which the taps are refused as degenerate (see `estimate_pose`).

    ``sign_rule``: "robust" (both cameras vote, see `estimate_pose`) or "paper" (eq. 2,
    camera 1 only; kept for studies, it never raises for sign ambiguity but flags it).
    ``min_axis_angle_deg``: the least angle between the estimated n_X' and n_Y' before eq. 3
    (taps of X and Y on the same axis). ``recover_weak_axis``: when the planes of only one
    axis meet below ``min_plane_angle_deg``, recover it from the other (see
    `estimate_pose`) instead of refusing the taps.

    The uncertainty of an estimate (`uncertainty`, which `estimate_pose` alone never
    computes): ``tap_sigma_px``, the standard deviation of each tap coordinate's error;
    ``min_sign_margin_sigma``, how many standard deviations of its noise the offset of X
    (or Y) from T along the axis must reach in a view that votes, for the axis's direction
    to count as decided; ``min_plane_angle_sigma``, how many standard deviations of its
    noise the angle between an axis's two planes must be; ``max_rotation_bound_deg``, the
    largest 95 % bound of an axis's direction error accepted. ``refine``: the backend's
    estimate is the least-squares refinement over all the taps (`checked.checked_pose`).
    """

    max_ray_gap_m: float = 0.05
    min_ray_angle_deg: float = 1.0
    min_plane_angle_deg: float = 2.0
    min_tap_separation_px: float = 3.0
    sign_rule: str = "robust"
    min_sign_evidence_px: float = 2.0
    min_axis_angle_deg: float = 45.0
    recover_weak_axis: bool = True
    tap_sigma_px: float = 1.5
    min_sign_margin_sigma: float = 3.0
    min_plane_angle_sigma: float = 3.0
    max_rotation_bound_deg: float = 25.0
    refine: bool = True

    def __post_init__(self) -> None:
        if self.sign_rule not in SIGN_RULES:
            raise ValueError(f"sign_rule must be one of {SIGN_RULES}, got {self.sign_rule!r}")
        for name in (
            "max_ray_gap_m",
            "min_ray_angle_deg",
            "min_plane_angle_deg",
            "min_tap_separation_px",
            "min_sign_evidence_px",
            "min_axis_angle_deg",
            "tap_sigma_px",
            "min_sign_margin_sigma",
            "min_plane_angle_sigma",
            "max_rotation_bound_deg",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.min_axis_angle_deg > 90.0:
            raise ValueError(f"min_axis_angle_deg must be <= 90, got {self.min_axis_angle_deg}")
        if self.tap_sigma_px <= 0.0:
            raise ValueError(f"tap_sigma_px must be > 0, got {self.tap_sigma_px}")


DEFAULT_CONFIG = EstimationConfig()


@dataclass(frozen=True)
class PoseUncertainty:
    """The first-order uncertainty of an estimate under tap noise (`uncertainty`).

    ``jacobian`` (6x12): d[T* (m), dtheta (rad)] / d[taps (px)], the taps in the order
    left T u, v, X u, v, Y u, v, then the right's; dtheta is the small rotation vector
    from the true frame to the estimated one in the object frame, ``R_est = R_true
    exp([dtheta]x)``. ``position_cov_m2`` (3x3, base frame) and ``rotation_cov_rad2``
    (3x3, object frame) are ``tap_sigma_px^2 J J^T``. The 95 % position ellipsoid:
    ``position_95_m`` its semi-axes, largest first, ``position_95_axes`` their unit
    directions (columns, base frame). ``axis_95_rad``: for each object axis (X, Y, Z), the
    angle its direction lies within with 95 % probability. ``sign_margin_px`` and
    ``sign_evidence_px``: for the X and the Y axis, in the left and the right view, the
    offset of the tap from T along the axis's image (`sign.axis_margin_px`) and the image
    length of 5 cm of the axis. ``plane_angles_rad``: the angles at which the two views'
    planes of X and of Y meet, with their Jacobian (2x12, rad/px) and standard deviations.
    """

    tap_sigma_px: float
    jacobian: np.ndarray
    position_cov_m2: np.ndarray
    rotation_cov_rad2: np.ndarray
    position_95_m: np.ndarray
    position_95_axes: np.ndarray
    axis_95_rad: np.ndarray
    sign_margin_px: tuple[tuple[float, float], tuple[float, float]]
    sign_evidence_px: tuple[tuple[float, float], tuple[float, float]]
    plane_angles_rad: tuple[float, float] = (math.pi / 2, math.pi / 2)
    plane_angle_jacobian: np.ndarray = field(default_factory=lambda: np.zeros((2, 12)))
    plane_angle_sd_rad: np.ndarray = field(default_factory=lambda: np.zeros(2))
    tap_keys: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class PoseEstimate:
    """The estimated object frame and its quality figures.

    ``position`` T* (3,) m and ``rotation`` R = [n_X'', n_Y'', n_X'' x n_Y''] (eq. 4) in the
    base frame; ``ray_gap_m`` the distance between the two rays through T; the plane angles
    (rad) between the two cameras' planes of X and of Y; ``kept`` the axis kept by eq. 3;
    ``sign_ambiguous_*`` whether the sign of eq. 2 rests on weak or contradicted evidence
    (only ever set with ``sign_rule="paper"``: the robust rule refuses such taps);
    ``uncertainty`` when it was computed (`uncertainty.checked_estimate`), else None.
    """

    position: np.ndarray
    rotation: np.ndarray
    ray_gap_m: float
    plane_angle_x_rad: float
    plane_angle_y_rad: float
    kept: str
    sign_ambiguous_x: bool
    sign_ambiguous_y: bool
    uncertainty: PoseUncertainty | None = None

    @property
    def pose(self) -> np.ndarray:
        """The 4x4 homogeneous transform base <- object."""
        pose = np.eye(4)
        pose[:3, :3] = self.rotation
        pose[:3, 3] = self.position
        return pose
