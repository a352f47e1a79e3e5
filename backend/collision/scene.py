"""The static scene the arm must keep clear of: obstacles as the world or a site describes
them, turned into what the collision model measures against.

An obstacle is any object with `name`, `shape` ("box", "cylinder", "plane"; "sphere"
too), `size` and `pose` (4x4, base frame, centred on the solid): the attributes of the
emulator's drawable primitives and of a site description, so either can be passed as it
is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import coal
import numpy as np

from . import solids

OBSTACLE_SHAPES = ("box", "cylinder", "sphere", "plane")


@runtime_checkable
class Obstacle(Protocol):
    """``size``: box (x, y, z) m; cylinder (radius, length along its local z) m; plane
    (extent x, y) m, taken as the half-space below it (normal = local z, extent unused)."""

    name: str
    shape: str
    size: Sequence[float]
    pose: np.ndarray


@dataclass(frozen=True, eq=False)
class SceneSolid:
    """One obstacle as the model holds it.

    Boxes and cylinders keep their box (`centre`, `rotation`, `half`) for the broad
    phase; a half-space keeps `normal` and `offset` (solid where normal . x <= offset).
    """

    name: str
    shape: str
    size: tuple[float, ...]
    pose: np.ndarray
    geometry: coal.CollisionGeometry
    placement: coal.Transform3s
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    half: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal: np.ndarray = field(default_factory=lambda: np.zeros(3))
    offset: float = 0.0

    @property
    def is_half_space(self) -> bool:
        return self.shape == "plane"


def scene_solid(obstacle: Obstacle) -> SceneSolid:
    """Check one obstacle and build its solid; ValueError for what the model cannot use."""
    name = str(obstacle.name)
    if obstacle.shape not in OBSTACLE_SHAPES:
        raise ValueError(
            f"obstacle {name!r}: shape {obstacle.shape!r} is not one of {OBSTACLE_SHAPES}"
        )
    pose = solids.rigid(obstacle.pose, f"obstacle {name!r}")
    if obstacle.shape == "plane":
        space = solids.half_space(pose)
        return SceneSolid(
            name,
            "plane",
            tuple(float(s) for s in obstacle.size),
            pose,
            space,
            coal.Transform3s(),
            normal=np.array(space.n, dtype=float),
            offset=float(space.d),
        )
    size = solids.check_size(obstacle.shape, obstacle.size, f"obstacle {name!r}")
    return SceneSolid(
        name,
        obstacle.shape,
        size,
        pose,
        solids.geometry(obstacle.shape, size),
        solids.transform(pose),
        centre=pose[:3, 3].copy(),
        rotation=pose[:3, :3].copy(),
        half=solids.half_extents(obstacle.shape, size),
    )


@dataclass(frozen=True)
class PlacedObstacle:
    """An obstacle made by the model itself (a released tool): the `Obstacle` attributes."""

    name: str
    shape: str
    size: tuple[float, ...]
    pose: np.ndarray
