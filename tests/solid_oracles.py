"""Independent geometry of boxes, cylinders and spheres for the tests: surface points on a
grid whose every surface point lies within a known distance (the covering radius) of a
sample, exact point-inside tests, and exact point-to-solid distances.

Solids are centred on their own frame: box (edge lengths x, y, z), cylinder (radius,
length along z), sphere (radius,). Nothing here uses coal or the collision model.
"""

from __future__ import annotations

import math

import numpy as np


def _grid(length: float, spacing: float) -> np.ndarray:
    """Points from -length/2 to +length/2, both ends included, at most `spacing` apart."""
    count = max(1, math.ceil(length / spacing))
    return np.linspace(-length / 2, length / 2, count + 1)


def _circle(radius: float, spacing: float) -> np.ndarray:
    """Angles around a circle of `radius` whose arcs are at most `spacing` long."""
    count = max(3, math.ceil(2 * math.pi * radius / spacing))
    return np.linspace(0.0, 2 * math.pi, count, endpoint=False)


def _box_surface(size, spacing: float) -> np.ndarray:
    half = np.asarray(size, dtype=float) / 2
    faces = []
    for axis in range(3):
        u, v = [k for k in range(3) if k != axis]
        gu, gv = np.meshgrid(_grid(size[u], spacing), _grid(size[v], spacing), indexing="ij")
        for sign in (-1.0, 1.0):
            face = np.zeros((gu.size, 3))
            face[:, u], face[:, v] = gu.ravel(), gv.ravel()
            face[:, axis] = sign * half[axis]
            faces.append(face)
    return np.concatenate(faces)


def _disc(radius: float, spacing: float) -> np.ndarray:
    """A disc in z = 0: rings at most `spacing` apart, each sampled at most `spacing`."""
    rings = max(1, math.ceil(radius / spacing))
    points = [np.zeros((1, 2))]
    for k in range(1, rings + 1):
        rho = radius * k / rings
        angles = _circle(rho, spacing)
        points.append(np.column_stack([rho * np.cos(angles), rho * np.sin(angles)]))
    return np.concatenate(points)


def _cylinder_surface(radius: float, length: float, spacing: float) -> np.ndarray:
    angles = _circle(radius, spacing)
    z = _grid(length, spacing)
    ga, gz = np.meshgrid(angles, z, indexing="ij")
    side = np.column_stack([radius * np.cos(ga.ravel()), radius * np.sin(ga.ravel()), gz.ravel()])
    disc = _disc(radius, spacing)
    caps = [np.column_stack([disc, np.full(len(disc), s * length / 2)]) for s in (-1, 1)]
    return np.concatenate([side, *caps])


def _sphere_surface(radius: float, spacing: float) -> np.ndarray:
    rings = max(2, math.ceil(math.pi * radius / spacing))
    points = []
    for polar in np.linspace(0.0, math.pi, rings + 1):
        rho = radius * math.sin(polar)
        angles = _circle(rho, spacing) if rho > 1e-12 else np.zeros(1)
        ring = np.column_stack(
            [
                rho * np.cos(angles),
                rho * np.sin(angles),
                np.full(len(angles), radius * math.cos(polar)),
            ]
        )
        points.append(ring)
    return np.concatenate(points)


def surface_points(shape: str, size, spacing: float) -> tuple[np.ndarray, float]:
    """(points (k, 3) on the solid's surface, covering radius m): every surface point is
    within the covering radius of a sample.

    Grids are at most `spacing` apart in each of two directions on a face or a side (a
    chord is shorter than its arc), so a surface point is at most spacing/2 along each
    from a sample; on a cap or a sphere's ring the two steps (across the rings, along a
    ring) add up to at most `spacing`. The radius returned is `spacing`, valid for all.
    """
    if shape == "box":
        return _box_surface(size, spacing), spacing
    if shape == "cylinder":
        return _cylinder_surface(size[0], size[1], spacing), spacing
    if shape == "sphere":
        return _sphere_surface(size[0], spacing), spacing
    raise ValueError(f"no surface for shape {shape!r}")


def inside(shape: str, size, points: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """Whether each point (k, 3), in the solid's frame, is inside the solid (within
    `tolerance` of it)."""
    p = np.atleast_2d(points)
    if shape == "box":
        return np.all(np.abs(p) <= np.asarray(size) / 2 + tolerance, axis=1)
    if shape == "cylinder":
        radial = np.hypot(p[:, 0], p[:, 1]) <= size[0] + tolerance
        return radial & (np.abs(p[:, 2]) <= size[1] / 2 + tolerance)
    if shape == "sphere":
        return np.linalg.norm(p, axis=1) <= size[0] + tolerance
    raise ValueError(f"no inside test for shape {shape!r}")


def distance_to(shape: str, size, points: np.ndarray) -> np.ndarray:
    """Exact distance (m) of each point (k, 3), in the solid's frame, from the solid (0
    inside it)."""
    p = np.atleast_2d(points)
    if shape == "box":
        outside = np.maximum(np.abs(p) - np.asarray(size) / 2, 0.0)
        return np.linalg.norm(outside, axis=1)
    if shape == "cylinder":
        radial = np.maximum(np.hypot(p[:, 0], p[:, 1]) - size[0], 0.0)
        axial = np.maximum(np.abs(p[:, 2]) - size[1] / 2, 0.0)
        return np.hypot(radial, axial)
    if shape == "sphere":
        return np.maximum(np.linalg.norm(p, axis=1) - size[0], 0.0)
    raise ValueError(f"no distance for shape {shape!r}")


def to_frame(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (k, 3) given in the base frame, expressed in the frame of `pose` (4x4)."""
    return (np.atleast_2d(points) - pose[:3, 3]) @ pose[:3, :3]


def to_base(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (k, 3) given in the frame of `pose` (4x4), expressed in the base frame."""
    return np.atleast_2d(points) @ pose[:3, :3].T + pose[:3, 3]
