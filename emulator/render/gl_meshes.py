"""Triangle meshes of the primitives for the GL renderer, and the scene's vertex layout.

A z-buffer needs no painter's splitting and the pinhole view needs no subdivision for the
lens (it bends the image afterwards), so a plane is one quad (lit per pixel), a box its
six faces in cells of at most `CELL_M` and a cylinder rings of side quads with smooth
normals (lit like a round surface) and two flat caps; objects are lit at their vertices,
which the cells make fine enough. Every triangle of a box or a cylinder winds
counter-clockwise seen from outside, so that the faces a solid turns away are culled
before they are rasterised (as the NumPy renderer culls them). Meshes are cached per
``(shape, size)``; a scene's composition (the list of shapes and sizes, constant while
the arm moves) is packed once into one vertex array whose every vertex carries the index
of its primitive, so that per frame only the primitives' matrices and colours change.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from .geometry import SHAPES

CHORD_M = 0.02  # longest side facet of a cylinder: round silhouettes at arm distances
CELL_M = 0.25  # longest edge along a box face or a cylinder's length: lit at the corners
MIN_SIDES = 16
MAX_SIDES = 96

VERTEX = np.dtype([("position", "<f4", 3), ("normal", "<f4", 3), ("part", "<i4")])


def _quads(corners: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quads (k, 4, 3) with per-corner normals (k, 4, 3) -> triangles (6k, 3), (6k, 3)."""
    fan = [0, 1, 2, 0, 2, 3]
    return corners[:, fan].reshape(-1, 3), normals[:, fan].reshape(-1, 3)


def _grid(axis: int, sign: float, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One face of a box as quads of at most `CELL_M` (lit at their corners)."""
    u, v = (axis + 1) % 3, (axis + 2) % 3
    su = np.linspace(-half[u], half[u], max(1, math.ceil(2.0 * half[u] / CELL_M - 1e-9)) + 1)
    sv = np.linspace(-half[v], half[v], max(1, math.ceil(2.0 * half[v] / CELL_M - 1e-9)) + 1)
    points = np.zeros((len(su), len(sv), 3))
    points[..., axis] = sign * half[axis]
    points[..., u] = su[:, None]
    points[..., v] = sv[None, :]
    quads = np.stack(
        [points[:-1, :-1], points[1:, :-1], points[1:, 1:], points[:-1, 1:]], axis=2
    ).reshape(-1, 4, 3)
    if sign < 0.0:  # the mirrored face: reversed, so that it too winds about its outside
        quads = quads[:, ::-1]
    return quads, np.broadcast_to(np.eye(3)[axis] * sign, quads.shape)


def _box(size: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    half = np.asarray(size, float) / 2.0
    faces = [_grid(axis, sign, half) for axis in range(3) for sign in (1.0, -1.0)]
    return _quads(np.concatenate([q for q, _ in faces]), np.concatenate([n for _, n in faces]))


def cylinder_sides(radius_m: float) -> int:
    """Side facets of a cylinder of ``radius_m``."""
    return int(np.clip(math.ceil(2.0 * math.pi * radius_m / CHORD_M), MIN_SIDES, MAX_SIDES))


def _cylinder(size: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    radius, length = size
    sides = cylinder_sides(radius)
    angles = np.linspace(0.0, 2.0 * math.pi, sides + 1)
    rim = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(sides + 1)])
    z = np.linspace(-length / 2.0, length / 2.0, max(1, math.ceil(length / CELL_M - 1e-9)) + 1)
    rings = radius * rim[None, :, :] + z[:, None, None] * np.array([0.0, 0.0, 1.0])
    low, high = rings[0], rings[-1]
    corners = np.stack([rings[:-1, :-1], rings[:-1, 1:], rings[1:, 1:], rings[1:, :-1]], axis=2)
    normals = np.broadcast_to(
        np.stack([rim[:-1], rim[1:], rim[1:], rim[:-1]], axis=1), corners.shape
    )
    positions, side_normals = _quads(corners.reshape(-1, 4, 3), normals.reshape(-1, 4, 3))
    parts_p, parts_n = [positions], [side_normals]
    for sign, cap in ((1.0, high), (-1.0, low)):
        centre = np.array([0.0, 0.0, sign * length / 2.0])
        rim_from, rim_to = (cap[:-1], cap[1:]) if sign > 0.0 else (cap[1:], cap[:-1])
        triangles = np.stack([np.broadcast_to(centre, (sides, 3)), rim_from, rim_to], axis=1)
        parts_p.append(triangles.reshape(-1, 3))
        parts_n.append(np.broadcast_to([0.0, 0.0, sign], (3 * sides, 3)))
    return np.concatenate(parts_p), np.concatenate(parts_n)


def _plane(size: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    sx, sy = np.asarray(size, float) / 2.0
    corners = np.array([[[-sx, -sy, 0.0], [sx, -sy, 0.0], [sx, sy, 0.0], [-sx, sy, 0.0]]])
    return _quads(corners, np.broadcast_to([0.0, 0.0, 1.0], (1, 4, 3)))


_BUILDERS = {"box": (_box, 3), "cylinder": (_cylinder, 2), "plane": (_plane, 2)}


@lru_cache(maxsize=1024)
def triangles(shape: str, size: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Positions and unit normals (3T, 3) of one primitive's triangles in its own frame, m.

    Cached; the arrays are read-only.
    """
    if shape not in _BUILDERS:
        raise ValueError(f"unknown primitive shape {shape!r}: expected one of {SHAPES}")
    builder, count = _BUILDERS[shape]
    if len(size) != count or not all(math.isfinite(s) and s > 0.0 for s in size):
        raise ValueError(f"a {shape} needs {count} positive finite sizes (m), got {size}")
    positions, normals = (np.ascontiguousarray(a, dtype=np.float32) for a in builder(size))
    positions.setflags(write=False)
    normals.setflags(write=False)
    return positions, normals


Composition = tuple[tuple[str, tuple[float, ...]], ...]


def composition(primitives: Sequence) -> Composition:
    """The key of a scene's layout: each primitive's shape and size, in order."""
    return tuple((p.shape, tuple(float(s) for s in p.size)) for p in primitives)


def layout(key: Composition) -> np.ndarray:
    """The vertices (`VERTEX` records) of all primitives of ``key``, in order."""
    meshes = [triangles(shape, size) for shape, size in key]
    out = np.empty(sum(len(p) for p, _ in meshes), VERTEX)
    start = 0
    for index, (positions, normals) in enumerate(meshes):
        end = start + len(positions)
        out["position"][start:end] = positions
        out["normal"][start:end] = normals
        out["part"][start:end] = index
        start = end
    return out
