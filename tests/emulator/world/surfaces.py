"""An oracle for contact that shares nothing with coal: the drawn primitives' surfaces
sampled densely, distances between the samples (scipy's cKDTree), samples of one solid
inside another by the primitive's own inequalities, and heights above the seabed.

Every surface point lies within ``spacing`` of a sample (grid cells are at most
``spacing`` on a side, so the half-diagonal is less), so the samples' distance exceeds the
solids' by less than the two spacings, and never falls below it for separate solids."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from emulator.world import geometry as geo
from emulator.world.geometry import Primitive


def _grid(lo: float, hi: float, spacing: float) -> np.ndarray:
    return np.linspace(lo, hi, max(2, math.ceil((hi - lo) / spacing) + 1))


def _box(size: tuple[float, ...], spacing: float) -> np.ndarray:
    half = np.array(size) / 2
    faces = []
    for axis in range(3):
        u, v = [k for k in range(3) if k != axis]
        gu, gv = np.meshgrid(_grid(-half[u], half[u], spacing), _grid(-half[v], half[v], spacing))
        for sign in (-1.0, 1.0):
            face = np.zeros((gu.size, 3))
            face[:, u], face[:, v], face[:, axis] = gu.ravel(), gv.ravel(), sign * half[axis]
            faces.append(face)
    return np.vstack(faces)


def _cylinder(radius: float, length: float, spacing: float) -> np.ndarray:
    length = abs(length)
    n = max(8, math.ceil(2 * math.pi * radius / spacing))
    angles = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    heights = _grid(-length / 2, length / 2, spacing)
    a, h = np.meshgrid(angles, heights)
    side = np.column_stack([radius * np.cos(a.ravel()), radius * np.sin(a.ravel()), h.ravel()])
    rings = []
    for r in _grid(0.0, radius, spacing):
        m = max(1, math.ceil(2 * math.pi * r / spacing))
        t = np.linspace(0.0, 2 * math.pi, m, endpoint=False)
        rings.append(np.column_stack([r * np.cos(t), r * np.sin(t), np.zeros(m)]))
    disc = np.vstack(rings)
    caps = [disc + np.array([0.0, 0.0, sign * length / 2]) for sign in (-1.0, 1.0)]
    return np.vstack([side, *caps])


@dataclass
class Sampled:
    """One finite primitive's surface samples (base frame) and what it needs to judge."""

    primitive: Primitive
    points: np.ndarray
    spacing: float

    @classmethod
    def of(cls, primitive: Primitive, spacing: float) -> Sampled:
        if primitive.shape == "box":
            local = _box(primitive.size, spacing)
        elif primitive.shape == "cylinder":
            local = _cylinder(*primitive.size, spacing)
        else:
            raise ValueError("a plane is judged by heights, not samples")
        return cls(primitive, geo.transform_points(primitive.pose, local), spacing)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Which points lie strictly inside the solid."""
        p = self.primitive
        local = geo.transform_points(np.linalg.inv(p.pose), points)
        if p.shape == "box":
            return np.all(np.abs(local) < np.array(p.size) / 2, axis=1)
        radius, length = p.size
        radial = np.hypot(local[:, 0], local[:, 1])
        return (radial < radius) & (np.abs(local[:, 2]) < abs(length) / 2)

    def depth_inside(self, points: np.ndarray) -> float:
        """How deep the deepest of the points lies inside the solid (0: none inside), m."""
        p = self.primitive
        local = geo.transform_points(np.linalg.inv(p.pose), points)
        if p.shape == "box":
            margins = np.array(p.size) / 2 - np.abs(local)
            depth = margins.min(axis=1)
        else:
            radius, length = p.size
            radial = radius - np.hypot(local[:, 0], local[:, 1])
            depth = np.minimum(radial, abs(length) / 2 - np.abs(local[:, 2]))
        return float(max(depth.max(), 0.0))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return geo.aabb(self.primitive.corners())


@dataclass(frozen=True)
class Verdict:
    """``touching``: True/False where the samples decide it, None where they cannot (the
    distance within the sampling's uncertainty of the tolerance); ``distance_m``: the
    samples' distance, an upper bound on the solids' (0 where one is inside the other)."""

    touching: bool | None
    distance_m: float
    slack_m: float


def judge(a: Sampled, b: Sampled | Primitive, tolerance_m: float) -> Verdict:
    """Whether ``a`` and ``b`` (sampled, or the seabed plane) are within the tolerance."""
    if isinstance(b, Primitive):  # the seabed: everything below its plane is solid
        height = float(a.points[:, 2].min() - b.pose[2, 3])
        return _verdict(height, a.spacing, tolerance_m)
    lo_a, hi_a = a.bounds()
    lo_b, hi_b = b.bounds()
    gap = float(np.linalg.norm(np.maximum(0.0, np.maximum(lo_a - hi_b, lo_b - hi_a))))
    if gap > tolerance_m:  # bounding boxes apart: so are the solids
        return Verdict(False, gap, 0.0)
    # Only samples within the other's bounding box (grown by the band that matters) can
    # be inside it or near it: a big ROV box is mostly far from any one link.
    near = tolerance_m + a.spacing + b.spacing
    points_a = _within(a.points, lo_b - near, hi_b + near)
    points_b = _within(b.points, lo_a - near, hi_a + near)
    if a.inside(points_b).any() or b.inside(points_a).any():
        return Verdict(True, 0.0, 0.0)
    if not len(points_a) or not len(points_b):  # every sample farther than `near` away
        return Verdict(False, near, a.spacing + b.spacing)
    distances, _ = cKDTree(points_b).query(points_a, distance_upper_bound=2 * near)
    return _verdict(float(distances.min()), a.spacing + b.spacing, tolerance_m)


def _within(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return points[np.all((points >= lo) & (points <= hi), axis=1)]


def _verdict(distance: float, slack: float, tolerance_m: float) -> Verdict:
    if distance <= tolerance_m:
        return Verdict(True, distance, slack)
    if distance > tolerance_m + slack:
        return Verdict(False, distance, slack)
    return Verdict(None, distance, slack)
