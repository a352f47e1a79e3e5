"""The data of a touch estimate: the taps, the estimation limits and the estimated pose."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

SIGN_RULES = ("robust", "paper")


class ImageTaps(NamedTuple):
    """The three taps in one image, (u, v) px each, distorted image coordinates."""

    t: tuple[float, float]
    x: tuple[float, float]
    y: tuple[float, float]


@dataclass(frozen=True)
class Taps:
    """All six taps: ``left`` is the paper's camera 1, ``right`` camera 2."""

    left: ImageTaps
    right: ImageTaps


@dataclass(frozen=True)
class EstimationConfig:
    """Limits below which the taps are refused as degenerate (see `estimate_pose`).

    ``sign_rule``: "robust" (both cameras vote, see `estimate_pose`) or "paper" (eq. 2,
    camera 1 only; kept for studies, it never raises for sign ambiguity but flags it).
    ``min_axis_angle_deg``: the least angle between the estimated n_X' and n_Y' before eq. 3
    (taps of X and Y on the same axis). ``recover_weak_axis``: when the planes of only one
    axis meet below ``min_plane_angle_deg``, recover it from the other (see
    `estimate_pose`) instead of refusing the taps.
    """

    max_ray_gap_m: float = 0.05
    min_ray_angle_deg: float = 1.0
    min_plane_angle_deg: float = 2.0
    min_tap_separation_px: float = 3.0
    sign_rule: str = "robust"
    min_sign_evidence_px: float = 2.0
    min_axis_angle_deg: float = 45.0
    recover_weak_axis: bool = True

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
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.min_axis_angle_deg > 90.0:
            raise ValueError(f"min_axis_angle_deg must be <= 90, got {self.min_axis_angle_deg}")


DEFAULT_CONFIG = EstimationConfig()


@dataclass(frozen=True)
class PoseEstimate:
    """The estimated object frame and its quality figures.

    ``position`` T* (3,) m and ``rotation`` R = [n_X'', n_Y'', n_X'' x n_Y''] (eq. 4) in the
    base frame; ``ray_gap_m`` the distance between the two rays through T; the plane angles
    (rad) between the two cameras' planes of X and of Y; ``kept`` the axis kept by eq. 3;
    ``sign_ambiguous_*`` whether the sign of eq. 2 rests on weak or contradicted evidence
    (only ever set with ``sign_rule="paper"``: the robust rule refuses such taps).
    """

    position: np.ndarray
    rotation: np.ndarray
    ray_gap_m: float
    plane_angle_x_rad: float
    plane_angle_y_rad: float
    kept: str
    sign_ambiguous_x: bool
    sign_ambiguous_y: bool

    @property
    def pose(self) -> np.ndarray:
        """The 4x4 homogeneous transform base <- object."""
        pose = np.eye(4)
        pose[:3, :3] = self.rotation
        pose[:3, 3] = self.position
        return pose
