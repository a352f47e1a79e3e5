"""The work site as built (``[site]`` in rig.toml): the ROV's front frame the arm is mounted
on, the tool's bucket, the gripping tool and the seabed, in the arm's base frame.

It is written once and read by both sides: the backend keeps the arm clear of it
(`backend.collision`), and the emulator builds its world from it (the world's scene is
the site plus what only the simulation knows: the cable, the grasp physics;
`emulator.world.config.SceneConfig`). The emulator's ``[emulator.scene]`` may still set
any of these keys to put the world somewhere other than where the backend believes it
is, as a survey error would (`protocol.config.read_config` fills the scene from the site).

Base frame: the arm base, x forward out of the ROV front, y left, z up; metres, degrees
only where a name says ``_deg``. Bucket frame: origin at the centre of the inner floor
(the floor's top face), z out of the opening. Tool frame: origin at the handle's centre,
z along the body from the tool's jaws up to the handle.

Why the defaults look as they do (paper Sec. 5, the cable gripping task): the gripping
tool leans in its bucket at 50 deg from vertical, top toward the arm. The jaw must seize
the handle with its approach axis along the tool (eq. 5 adds T_tool along the approach),
and this arm cannot point its TCP straight down at the bucket's height (elbow bending
only upward, wrist pitch +-60 deg): a 40 deg front-top approach can.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, Field, field_validator, model_validator

from .config import Section
from .urdf import Origin, origin_matrix

COORDINATE_LIMIT_M = 20.0


def _finite(name: str, values: list[float], limit: float) -> list[float]:
    if not all(math.isfinite(v) and abs(v) <= limit for v in values):
        raise ValueError(f"{name} entries must be finite and within +-{limit}, got {values}")
    return values


def _rgb(values: list[float]) -> list[float]:
    if not all(0.0 <= c <= 1.0 for c in values):
        raise ValueError(f"rgb entries must lie in 0 .. 1, got {values}")
    return values


Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Position = Annotated[Vector3, AfterValidator(lambda v: _finite("position", v, COORDINATE_LIMIT_M))]
Angles = Annotated[Vector3, AfterValidator(lambda v: _finite("angle", v, 360.0))]
Colour = Annotated[Vector3, AfterValidator(_rgb)]


class Pose(Section):
    """A pose in the base frame: position and fixed-axis roll, pitch, yaw (URDF order)."""

    position_m: Position = Field(description="origin in the base frame, m")
    rpy_deg: Angles = Field(
        default=[0.0] * 3, description="fixed-axis roll, pitch, yaw (R = Rz Ry Rx), deg"
    )


class RovBox(Section):
    """One box of the ROV's front frame, which the arm is mounted on."""

    name: str = Field(min_length=1, max_length=40, description="unique name, e.g. 'frame'")
    size_m: Vector3 = Field(description="edge lengths along the box's x, y, z, m")
    pose: Pose = Field(description="the box centre's pose in the base frame")
    rgb: Colour = Field(default=[0.88, 0.88, 0.85], description="colour, 0 .. 1")

    @field_validator("size_m")
    @classmethod
    def _size(cls, v: list[float]) -> list[float]:
        if not all(0.001 <= s <= 10.0 for s in v):
            raise ValueError(f"size_m entries must lie in 0.001 .. 10 m, got {v}")
        return v


def _rov_box(name: str, lo: list[float], hi: list[float], rgb: list[float]) -> RovBox:
    centre = [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]
    size = [round(b - a, 6) for a, b in zip(lo, hi, strict=True)]
    return RovBox(name=name, size_m=size, pose=Pose(position_m=centre), rgb=rgb)


DEFAULT_ROV = [
    _rov_box("frame", [-1.0, -0.85, -0.9], [-0.15, 0.85, 0.55], [0.9, 0.9, 0.88]),
    _rov_box("skid", [-1.05, -0.75, -1.05], [-0.05, 0.75, -0.9], [0.55, 0.57, 0.6]),
    _rov_box("equipment", [-0.9, -0.45, 0.55], [-0.4, 0.45, 0.8], [0.35, 0.4, 0.45]),
]


class BucketConfig(Section):
    """The tool's bucket: a box open at the top (four walls and a floor)."""

    position_m: Position = Field(
        default=[1.40, -0.65, -1.225],
        description="centre of the inner floor (the floor's top face) in the base frame, m",
    )
    rpy_deg: Angles = Field(
        default=[0.0, -50.0, -25.0],
        description="orientation, fixed-axis roll, pitch, yaw, deg; its z comes out of the opening",
    )
    inner_size_m: Vector3 = Field(
        default=[0.2, 0.2, 0.22], description="inner width x, width y and depth, m"
    )
    wall_thickness_m: float = Field(0.01, ge=0.002, le=0.1, description="walls and floor, m")
    rgb: Colour = Field(default=[0.15, 0.35, 0.65], description="colour, 0 .. 1")

    @field_validator("inner_size_m")
    @classmethod
    def _size(cls, v: list[float]) -> list[float]:
        if not all(0.02 <= s <= 2.0 for s in v):
            raise ValueError(f"inner_size_m entries must lie in 0.02 .. 2 m, got {v}")
        return v


class HandleConfig(Section):
    """The bar across the tool's top end, which the arm's jaw closes on."""

    length_m: float = Field(0.14, ge=0.02, le=0.5, description="bar length, m")
    radius_m: float = Field(0.015, ge=0.003, le=0.045, description="bar radius, m")
    axis: Vector3 = Field(
        default=[0.0, 1.0, 0.0],
        description="bar direction in the tool frame (normalised; perpendicular to its z)",
    )

    @field_validator("axis")
    @classmethod
    def _axis(cls, v: list[float]) -> list[float]:
        norm = math.sqrt(sum(c * c for c in v))
        if not math.isfinite(norm) or norm < 1e-6:
            raise ValueError(f"axis must be a non-zero finite vector, got {v}")
        if abs(v[2]) / norm > 1e-3:
            raise ValueError(f"axis must be perpendicular to the tool's z axis, got {v}")
        return v


class ToolJawsConfig(Section):
    """The tool's own jaws at its lower end: two fingers moving along the handle's axis."""

    closed_gap_mm: float = Field(10.0, ge=0.0, le=200.0, description="gap when closed, mm")
    open_gap_mm: float = Field(120.0, ge=1.0, le=300.0, description="gap when open, mm")
    finger_length_m: float = Field(0.08, ge=0.01, le=0.3, description="along the tool axis, m")
    finger_thickness_m: float = Field(
        0.015, ge=0.002, le=0.05, description="along the travel axis, m"
    )
    finger_width_m: float = Field(0.03, ge=0.005, le=0.2, description="across the tool, m")
    tip_beyond_m: float = Field(
        0.01, ge=0.0, le=0.2, description="fingertips beyond the grip centre along the tool, m"
    )

    @model_validator(mode="after")
    def _gaps(self) -> ToolJawsConfig:
        if self.open_gap_mm <= self.closed_gap_mm:
            raise ValueError(
                f"open_gap_mm ({self.open_gap_mm}) must exceed closed_gap_mm ({self.closed_gap_mm})"
            )
        if self.tip_beyond_m >= self.finger_length_m:
            raise ValueError("tip_beyond_m must be shorter than finger_length_m")
        return self


class ToolConfig(Section):
    """The gripping tool: a T-handle on a body, its own jaws at the lower end."""

    length_mm: float = Field(
        300.0,
        ge=50.0,
        le=2000.0,
        description="T_tool of paper eq. 5: handle centre to the tool jaws' grip centre, mm "
        "(the backend's assist.tool_length_mm must match)",
    )
    body_radius_m: float = Field(0.025, ge=0.005, le=0.2, description="body radius, m")
    handle: HandleConfig = HandleConfig()
    jaws: ToolJawsConfig = ToolJawsConfig()
    initial_pose: Pose | None = Field(
        None,
        description="the tool frame's initial pose; none = standing on the bucket's floor "
        "centre along the bucket's axis, with the bucket's orientation",
    )

    @model_validator(mode="after")
    def _body(self) -> ToolConfig:
        body_m = self.length_mm / 1000 + self.jaws.tip_beyond_m - self.jaws.finger_length_m
        if body_m <= self.handle.radius_m + 0.02:  # yoke (0.02 m) plus a visible body
            raise ValueError(
                f"length_mm {self.length_mm} leaves no body between the handle and the jaws"
            )
        return self


class SiteConfig(Section):
    """The static work site: seabed, ROV boxes, bucket, and the tool (where it rests)."""

    seabed_z_m: float = Field(-1.6, ge=-20.0, le=0.0, description="seabed height, m")
    rov: list[RovBox] = Field(
        default=DEFAULT_ROV, max_length=50, description="boxes of the ROV's front frame"
    )
    bucket: BucketConfig = BucketConfig()
    tool: ToolConfig = ToolConfig()

    @field_validator("rov")
    @classmethod
    def _unique(cls, v: list[RovBox]) -> list[RovBox]:
        names = [b.name for b in v]
        reserved = {"bucket", "tool", "cable", "seabed"}
        for name in names:
            if names.count(name) > 1 or name in reserved:
                raise ValueError(f"ROV box name {name!r} is repeated or reserved")
        return v


# -- the site's solids ------------------------------------------------------------------------
SEABED_SIZE_M = 16.0  # the seabed is drawn as a square this wide ...
SEABED_CENTRE_X_M = 4.0  # ... centred this far ahead; as a solid it is a half-space

SolidShape = Literal["box", "cylinder", "plane"]


@dataclass(frozen=True, eq=False)
class Solid:
    """One solid of the site. ``size``: box (x, y, z) edges, m; plane (x, y) extent, m,
    normal = local z, solid below it. ``pose``: 4x4, base frame, centred on the solid."""

    name: str
    shape: SolidShape
    size: tuple[float, ...]
    pose: np.ndarray


def pose_matrix(position_m: list[float], rpy_deg: list[float]) -> np.ndarray:
    """4x4 pose from a position (m) and fixed-axis roll, pitch, yaw (deg), URDF order."""
    rpy = tuple(math.radians(a) for a in rpy_deg)
    return origin_matrix(Origin(tuple(float(v) for v in position_m), rpy))


def _translation(xyz: tuple[float, float, float]) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, 3] = xyz
    return transform


def bucket_pose(bucket: BucketConfig) -> np.ndarray:
    return pose_matrix(bucket.position_m, bucket.rpy_deg)


def bucket_solids(bucket: BucketConfig) -> list[Solid]:
    """The floor and four walls (open at the top), base frame."""
    ix, iy, depth = bucket.inner_size_m
    wall = bucket.wall_thickness_m
    local = [
        ("bucket_floor", (ix + 2 * wall, iy + 2 * wall, wall), (0.0, 0.0, -wall / 2)),
        ("bucket_wall_+x", (wall, iy + 2 * wall, depth), ((ix + wall) / 2, 0.0, depth / 2)),
        ("bucket_wall_-x", (wall, iy + 2 * wall, depth), (-(ix + wall) / 2, 0.0, depth / 2)),
        ("bucket_wall_+y", (ix, wall, depth), (0.0, (iy + wall) / 2, depth / 2)),
        ("bucket_wall_-y", (ix, wall, depth), (0.0, -(iy + wall) / 2, depth / 2)),
    ]
    pose = bucket_pose(bucket)
    return [Solid(n, "box", size, pose @ _translation(c)) for n, size, c in local]


def rov_solids(site: SiteConfig) -> list[Solid]:
    return [
        Solid(b.name, "box", tuple(b.size_m), pose_matrix(b.pose.position_m, b.pose.rpy_deg))
        for b in site.rov
    ]


def seabed_solid(site: SiteConfig) -> Solid:
    pose = _translation((SEABED_CENTRE_X_M, 0.0, site.seabed_z_m))
    return Solid("seabed", "plane", (SEABED_SIZE_M, SEABED_SIZE_M), pose)


def static_solids(site: SiteConfig) -> list[Solid]:
    """Everything of the site that never moves: the ROV's boxes, the bucket, the seabed."""
    return [*rov_solids(site), *bucket_solids(site.bucket), seabed_solid(site)]


def tool_rest_pose(site: SiteConfig) -> np.ndarray:
    """Where the tool rests before anyone moves it: ``tool.initial_pose``, or standing on
    the bucket's floor centre along the bucket's axis (fingertips on the floor), its axes
    the bucket's."""
    tool = site.tool
    if tool.initial_pose is not None:
        return pose_matrix(tool.initial_pose.position_m, tool.initial_pose.rpy_deg)
    height = tool.length_mm / 1000 + tool.jaws.tip_beyond_m
    return bucket_pose(site.bucket) @ _translation((0.0, 0.0, height))
