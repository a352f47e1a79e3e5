"""Scene primitives -> flat-coloured convex polygons with outward normals.

A primitive (box, cylinder, plane) is tessellated once per ``(shape, size)`` in its own frame
(cached: the arm's links keep their sizes, only their poses change at 20 fps) and then moved
into the camera frame each frame with one rigid transform. Long edges are subdivided to at
most ``max_edge_m`` so that the straight image edges between projected vertices follow the
lens distortion closely. Every polygon is convex, which lets the rasteriser use
``cv2.fillConvexPoly`` and the clipper stay convex.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np

SHAPES = ("box", "cylinder", "plane")
MAX_EDGE_M = 0.25  # 1 m away at the image border, the default lens bends it < 0.4 px
MIN_SIDES = 16  # cylinder facets: enough for a round silhouette at arm distances
MAX_SIDES = 64


class Primitive(Protocol):
    """What the renderer needs of a scene primitive (structural: any object with these).

    ``size``: box (x, y, z) full lengths; cylinder (radius, length) along local z, centred;
    plane (x extent, y extent) in local xy, centred, normal local +z; all in m.
    ``pose``: 4x4 homogeneous transform base <- primitive, m. ``rgb``: 3 floats in 0..1.
    """

    @property
    def shape(self) -> str: ...

    @property
    def size(self) -> Sequence[float]: ...

    @property
    def pose(self) -> np.ndarray: ...

    @property
    def rgb(self) -> Sequence[float]: ...

    @property
    def name(self) -> str: ...


@dataclass(frozen=True)
class Mesh:
    """One primitive's polygons in its own frame, packed flat (see `Polygons`); read-only."""

    vertices: np.ndarray
    offsets: np.ndarray
    normals: np.ndarray
    shade_points: np.ndarray
    closed: bool

    @property
    def count(self) -> int:
        """Number of polygons."""
        return len(self.offsets) - 1


@dataclass(frozen=True)
class Polygons:
    """Convex polygons packed flat: polygon i is ``vertices[offsets[i]:offsets[i + 1]]``.

    vertices (M, 3) m; offsets (P + 1,) int; normals (P, 3) unit; shade_points (P, 3) m:
    where a polygon is lit and its distance through the water measured, on its plane: the
    cell's centre, or a box face's centre so that each face of a box is one colour (per-cell
    light would show a box's tessellation); rgb (P, 3) in 0..1; closed (P,) bool: part of a
    solid, so a face turned away from the viewer is hidden and may be culled; owner (P,)
    int: index of the primitive in the input.
    """

    vertices: np.ndarray
    offsets: np.ndarray
    normals: np.ndarray
    shade_points: np.ndarray
    rgb: np.ndarray
    closed: np.ndarray
    owner: np.ndarray

    @property
    def count(self) -> int:
        """Number of polygons."""
        return len(self.offsets) - 1

    def sizes(self) -> np.ndarray:
        """Vertices per polygon, (P,) int."""
        return np.diff(self.offsets)

    def rebuild(self, vertices: np.ndarray, sizes: np.ndarray, index: np.ndarray) -> Polygons:
        """New polygons of ``sizes`` vertices each, with the attributes of polygons ``index``."""
        offsets = np.zeros(len(sizes) + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        return Polygons(
            vertices,
            offsets,
            self.normals[index],
            self.shade_points[index],
            self.rgb[index],
            self.closed[index],
            self.owner[index],
        )

    def select(self, keep: np.ndarray) -> Polygons:
        """The polygons where the (P,) bool mask ``keep`` is true."""
        sizes = self.sizes()
        vertices = self.vertices[np.repeat(keep, sizes)]
        return self.rebuild(vertices, sizes[keep], np.flatnonzero(keep))


def _pack(blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]], closed: bool) -> Mesh:
    """Pack blocks of equal-size polygons (k, n, 3) with normals and shade points (k | 1, 3).

    A shade point None means each polygon's own centre.
    """
    vertices = np.concatenate([b.reshape(-1, 3) for b, _, _ in blocks])
    sizes = np.concatenate([np.full(len(b), b.shape[1]) for b, _, _ in blocks])
    offsets = np.zeros(len(sizes) + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    normals = np.concatenate([np.broadcast_to(n, (len(b), 3)) for b, n, _ in blocks])
    points = np.concatenate(
        [b.mean(axis=1) if p is None else np.broadcast_to(p, (len(b), 3)) for b, _, p in blocks]
    )
    for array in (vertices, offsets, normals, points):
        array.setflags(write=False)  # shared through the cache
    return Mesh(vertices, offsets, normals, points, closed)


def _cells(length: float, max_edge_m: float) -> int:
    return max(1, math.ceil(length / max_edge_m - 1e-9))


def _grid(origin: np.ndarray, a: np.ndarray, b: np.ndarray, max_edge_m: float) -> np.ndarray:
    """The quads (k, 4, 3) tiling the parallelogram origin + [0, 1] a + [0, 1] b."""
    na = _cells(float(np.linalg.norm(a)), max_edge_m)
    nb = _cells(float(np.linalg.norm(b)), max_edge_m)
    s = np.linspace(0.0, 1.0, na + 1)
    t = np.linspace(0.0, 1.0, nb + 1)
    points = origin + s[:, None, None] * a + t[None, :, None] * b  # (na + 1, nb + 1, 3)
    return np.stack(
        [points[:-1, :-1], points[1:, :-1], points[1:, 1:], points[:-1, 1:]], axis=2
    ).reshape(-1, 4, 3)


def _box(size: tuple[float, ...], max_edge_m: float) -> Mesh:
    half = np.asarray(size, float) / 2.0
    blocks = []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        a = np.zeros(3)
        b = np.zeros(3)
        a[u] = 2.0 * half[u]
        b[v] = 2.0 * half[v]
        for sign in (1.0, -1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            origin = half[axis] * normal - half[u] * np.eye(3)[u] - half[v] * np.eye(3)[v]
            blocks.append((_grid(origin, a, b, max_edge_m), normal, half[axis] * normal))
    return _pack(blocks, closed=True)


def _cylinder(size: tuple[float, ...], max_edge_m: float) -> Mesh:
    radius, length = size
    sides = int(np.clip(math.ceil(2.0 * math.pi * radius / max_edge_m), MIN_SIDES, MAX_SIDES))
    angles = np.linspace(0.0, 2.0 * math.pi, sides + 1)
    rim = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(sides + 1)])  # unit circle
    z = np.linspace(-length / 2.0, length / 2.0, _cells(length, max_edge_m) + 1)
    points = radius * rim[:, None, :] + z[None, :, None] * np.array([0.0, 0.0, 1.0])
    quads = np.stack(
        [points[:-1, :-1], points[1:, :-1], points[1:, 1:], points[:-1, 1:]], axis=2
    )  # (sides, rings, 4, 3)
    mid = (angles[:-1] + angles[1:]) / 2.0
    normals = np.column_stack([np.cos(mid), np.sin(mid), np.zeros(sides)])
    rings = quads.shape[1]
    blocks = [(quads.reshape(-1, 4, 3), np.repeat(normals, rings, axis=0), None)]
    for sign in (1.0, -1.0):
        cap = radius * rim[:-1] + np.array([0.0, 0.0, sign * length / 2.0])
        blocks.append((cap[None], np.array([0.0, 0.0, sign]), None))
    return _pack(blocks, closed=True)


def _plane(size: tuple[float, ...], max_edge_m: float) -> Mesh:
    sx, sy = size
    origin = np.array([-sx / 2.0, -sy / 2.0, 0.0])
    quads = _grid(origin, np.array([sx, 0.0, 0.0]), np.array([0.0, sy, 0.0]), max_edge_m)
    return _pack([(quads, np.array([0.0, 0.0, 1.0]), None)], closed=False)  # seen from both sides


_BUILDERS = {"box": (_box, 3), "cylinder": (_cylinder, 2), "plane": (_plane, 2)}


@lru_cache(maxsize=1024)
def mesh(shape: str, size: tuple[float, ...], max_edge_m: float = MAX_EDGE_M) -> Mesh:
    """The polygons of one primitive in its own frame (cached; arrays are read-only)."""
    if shape not in _BUILDERS:
        raise ValueError(f"unknown primitive shape {shape!r}: expected one of {SHAPES}")
    builder, length = _BUILDERS[shape]
    if len(size) != length or not all(math.isfinite(s) and s > 0.0 for s in size):
        raise ValueError(f"a {shape} needs {length} positive finite sizes (m), got {size}")
    return builder(size, max_edge_m)


@dataclass(frozen=True)
class _Layout:
    """The meshes of a scene's primitives, in order, packed together (in their own frames)."""

    mesh: Polygons  # rgb unset
    vertex_owner: np.ndarray  # (M,) int


@lru_cache(maxsize=32)
def _layout(key: tuple[tuple[str, tuple[float, ...]], ...], max_edge_m: float) -> _Layout:
    """Cached per scene composition: frame to frame only the poses (and colours) change."""
    meshes = [mesh(shape, size, max_edge_m) for shape, size in key]
    sizes = np.concatenate([np.diff(m.offsets) for m in meshes])
    owner = np.repeat(np.arange(len(meshes)), [m.count for m in meshes])
    packed = Polygons(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        np.concatenate([m.normals for m in meshes]),
        np.concatenate([m.shade_points for m in meshes]),
        np.zeros((len(owner), 3)),
        np.repeat([m.closed for m in meshes], [m.count for m in meshes]),
        owner,
    )
    for array in (packed.offsets, packed.closed, packed.owner):
        array.setflags(write=False)  # handed out with every frame's polygons
    return _Layout(packed, np.repeat(owner, sizes))


def to_camera(
    primitives: Sequence[Primitive], T_camera_base: np.ndarray, max_edge_m: float = MAX_EDGE_M
) -> Polygons:
    """All polygons of ``primitives`` in the camera frame (m), with each primitive's colour.

    ``T_camera_base``: 4x4, camera <- base. One batched transform for all vertices.
    """
    if len(primitives) == 0:
        empty = np.zeros((0, 3))
        none = np.zeros(0, np.int64)
        return Polygons(empty, np.zeros(1, np.int64), empty, empty, empty, none > 0, none)
    key = tuple((p.shape, tuple(float(s) for s in p.size)) for p in primitives)
    layout = _layout(key, max_edge_m)
    local = layout.mesh
    try:
        poses = np.array([p.pose for p in primitives], dtype=float)
    except ValueError:
        poses = np.zeros(0)  # ragged: reported below
    if poses.shape != (len(primitives), 4, 4):
        shapes = sorted({np.shape(p.pose) for p in primitives})
        raise ValueError(f"a primitive's pose must be a 4x4 transform, got shapes {shapes}")
    T = T_camera_base @ poses  # (n, 4, 4)
    R, t = T[:, :3, :3], T[:, :3, 3]
    per_vertex, per_polygon = layout.vertex_owner, local.owner
    vertices = np.einsum("mij,mj->mi", R[per_vertex], local.vertices) + t[per_vertex]
    R_polygon = R[per_polygon]
    normals = np.einsum("pij,pj->pi", R_polygon, local.normals)
    points = np.einsum("pij,pj->pi", R_polygon, local.shade_points) + t[per_polygon]
    rgb = np.array([p.rgb for p in primitives], dtype=float)[per_polygon]
    return Polygons(vertices, local.offsets, normals, points, rgb, local.closed, per_polygon)


def cull_back_faces(polygons: Polygons) -> Polygons:
    """Drop faces of solids turned away from the camera at the origin (they are hidden)."""
    facing = np.einsum("ij,ij->i", polygons.normals, polygons.shade_points) < 0.0
    return polygons.select(facing | ~polygons.closed)
