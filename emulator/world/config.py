"""The emulated world's scene (``[emulator.scene]``): the work site as built (`protocol.site`:
ROV, bucket, tool, seabed), filled in from ``[site]`` where this section leaves a key
out, plus what only the simulation knows: the cable and the grasp physics.

Base frame: the arm base, x forward out of the ROV front, y left, z up; metres, degrees
only where a name says ``_deg``. The frames of the bucket and the tool are described in
`geometry.py`. `validate_scene` checks a scene against itself and the cameras.

Why the cable lies as it does (paper Sec. 5, the cable gripping task): it runs forward
along the seabed (a cable-burying ROV follows its cable), so the tool's fingers straddle
it horizontally while the tool comes down 45 deg along it.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field, field_validator

from protocol.board import DEFAULT_BOARD, BoardSpec
from protocol.config import Section
from protocol.site import (
    BucketConfig,
    HandleConfig,
    Pose,
    Position,
    RovBox,
    SiteConfig,
    ToolConfig,
    ToolJawsConfig,
)

from .validate import validate_scene

__all__ = [
    "BucketConfig",
    "CableConfig",
    "GraspTolerances",
    "HandleConfig",
    "Pose",
    "RovBox",
    "SceneConfig",
    "ToolConfig",
    "ToolJawsConfig",
    "validate_scene",
]

# Forward along the seabed (axis at seabed + radius), bowing gently to the left; points
# 1 .. 3 lie where the arm can bring the seized tool down on it (tasks.py).
DEFAULT_CABLE_POINTS = [
    [1.15, 0.2867, -1.58],
    [1.30, 0.2967, -1.58],
    [1.45, 0.3000, -1.58],
    [1.60, 0.2967, -1.58],
    [1.75, 0.2867, -1.58],
    [1.90, 0.2700, -1.58],
    [2.05, 0.2467, -1.58],
    [2.20, 0.2167, -1.58],
    [2.35, 0.1800, -1.58],
]


class CableConfig(Section):
    """The cable on the seabed: a polyline of its axis with a constant radius."""

    points_m: list[Position] = Field(
        default=DEFAULT_CABLE_POINTS,
        min_length=2,
        max_length=200,
        description="points of the cable's axis in the base frame, m",
    )
    radius_m: float = Field(0.02, ge=0.002, le=0.2, description="cable radius, m")

    @field_validator("points_m")
    @classmethod
    def _points(cls, v: list[list[float]]) -> list[list[float]]:
        steps = np.linalg.norm(np.diff(np.asarray(v, float), axis=0), axis=1)
        if np.any(steps < 1e-3):
            raise ValueError(f"points_m[{int(np.argmin(steps)) + 1}] repeats the point before it")
        return v


class GraspTolerances(Section):
    """How far from perfect a grasp may be and still hold (see `grasp.py`)."""

    handle_position_tolerance_mm: float = Field(
        25.0, gt=0.0, le=200.0, description="TCP to the handle's axis, at most, mm"
    )
    handle_angle_tolerance_deg: float = Field(
        15.0, gt=0.0, le=60.0, description="handle axis to the TCP z axis, at most, deg"
    )
    cable_tolerance_mm: float = Field(
        30.0, gt=0.0, le=200.0, description="tool jaws' grip centre to the cable axis, mm"
    )
    cable_angle_tolerance_deg: float = Field(
        30.0, gt=0.0, le=80.0, description="cable to the plane the tool's fingers close in, deg"
    )


class SceneConfig(SiteConfig):
    """Everything in the emulated world but the arm (which comes from the URDF): the site
    (`protocol.site`, unless ``[emulator.scene]`` moves part of it) and what only the
    simulation knows, the cable and the grasp physics."""

    cable: CableConfig = CableConfig()
    grasp: GraspTolerances = GraspTolerances()
    board: BoardSpec = Field(
        DEFAULT_BOARD,
        description="the calibration board the harness can place (absent until placed)",
    )
