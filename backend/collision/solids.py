"""The solids the collision model knows: coal geometry for them, and the covering spheres
its broad phase bounds distances with.

A solid is a shape name and its size, centred on its own frame: "box" (edge lengths x, y,
z), "cylinder" (radius, length along local z), "sphere" (radius,) and, for obstacles only,
"plane" (a half-space, see `half_space`). Metres throughout.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import coal
import numpy as np

SOLID_SHAPES = ("box", "cylinder", "sphere")
SIZE_LENGTHS = {"box": 3, "cylinder": 2, "sphere": 1}


def check_size(shape: str, size: Sequence[float], what: str) -> tuple[float, ...]:
    """The size as floats, or ValueError naming `what` if it does not fit the shape."""
    if shape not in SIZE_LENGTHS:
        raise ValueError(f"{what}: shape {shape!r} is not one of {', '.join(SIZE_LENGTHS)}")
    values = tuple(float(v) for v in size)
    if len(values) != SIZE_LENGTHS[shape] or not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(
            f"{what}: a {shape} needs {SIZE_LENGTHS[shape]} finite sizes > 0 m, got {size!r}"
        )
    return values


RIGID_TOLERANCE = 1e-6  # |R^T R - I| accepted in a pose


def rigid(pose, what: str) -> np.ndarray:
    """The pose as a read-only float 4x4, or ValueError naming `what` unless it is a
    finite rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    matrix = np.array(pose, dtype=float)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"{what}: the pose must be a finite 4x4 transform")
    rotation = matrix[:3, :3]
    off = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if off > RIGID_TOLERANCE or np.linalg.det(rotation) < 0 or np.any(matrix[3] != (0, 0, 0, 1)):
        raise ValueError(f"{what}: the pose must be a rigid transform (rotation off by {off:.2g})")
    matrix.flags.writeable = False
    return matrix


def geometry(shape: str, size: Sequence[float]) -> coal.CollisionGeometry:
    """The coal solid, centred on its frame like the URDF's and the scene's solids."""
    if shape == "box":
        return coal.Box(*size)
    if shape == "cylinder":
        return coal.Cylinder(size[0], size[1])
    return coal.Sphere(size[0])


def half_extents(shape: str, size: Sequence[float]) -> np.ndarray:
    """Half edge lengths of the solid's box in its own frame (a cylinder: its bounding box)."""
    if shape == "box":
        return np.asarray(size, dtype=float) / 2
    if shape == "cylinder":
        return np.array([size[0], size[0], size[1] / 2])
    return np.full(3, float(size[0]))


def covering_spheres(shape: str, size: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """(centres (k, 3), radii (k,)) of spheres whose union contains the solid, own frame.

    A cylinder is cut into slices no longer than its radius, each slice inside the sphere
    through its rims (radius at most 1.12 x the cylinder's); a box into near-cubic cells,
    each inside its circumsphere. The broad phase's bound is off by at most that excess.
    """
    if shape == "sphere":
        return np.zeros((1, 3)), np.array([float(size[0])])
    if shape == "cylinder":
        radius, length = float(size[0]), float(size[1])
        count = max(1, math.ceil(length / radius))
        half = length / (2 * count)
        z = -length / 2 + half * (2 * np.arange(count) + 1)
        centres = np.column_stack([np.zeros(count), np.zeros(count), z])
        return centres, np.full(count, math.hypot(radius, half))
    edges = np.asarray(size, dtype=float)
    # Cells no longer than twice the box's smallest edge, nor than a third of its longest.
    cell = max(2 * edges.min(), edges.max() / 3)
    counts = np.maximum(1, np.ceil(edges / cell - 1e-9)).astype(int)
    steps = edges / counts
    axes = [-e / 2 + s * (np.arange(c) + 0.5) for e, s, c in zip(edges, steps, counts, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid, np.full(len(grid), float(np.linalg.norm(steps) / 2))


def half_space(pose: np.ndarray) -> coal.Halfspace:
    """The solid below a plane through the pose's origin, normal = the pose's z (base frame).

    A plane obstacle (the seabed) is solid on its far side, however far it extends: its
    drawn extent says nothing about where an arm may go under it.
    """
    normal = np.asarray(pose, dtype=float)[:3, 2]
    normal = normal / np.linalg.norm(normal)
    return coal.Halfspace(normal, float(normal @ np.asarray(pose, dtype=float)[:3, 3]))


def transform(pose: np.ndarray) -> coal.Transform3s:
    pose = np.asarray(pose, dtype=float)
    return coal.Transform3s(np.ascontiguousarray(pose[:3, :3]), np.ascontiguousarray(pose[:3, 3]))
