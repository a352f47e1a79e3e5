"""Painter's order: far to near by mean camera depth, with plane primitives as splitters.

Sorting by mean depth alone fails where an object stands on a large plane: a seabed cell
that reaches under a rock can have a nearer mean depth than the rock's lower faces and be
painted over them. A plane primitive settles those cases exactly, as a node of a BSP tree:
nothing on the camera's side of its supporting plane can be hidden by it, and it can hide
anything on the other side. So the order is lexicographic in (side of plane 1, side of
plane 2, ..., -depth) with side 0 = far side, 1 = on the plane, 2 = camera side; a polygon
is classed by its mean vertex (objects sunk a little into the seabed count as above it).
"""

from __future__ import annotations

import numpy as np

from .geometry import Polygons

ON_PLANE_M = 1e-4  # a polygon this close to a splitter's plane lies in it


def paint_order(polygons: Polygons) -> np.ndarray:
    """Indices of ``polygons`` (camera frame, camera at the origin) in the order to paint."""
    starts = polygons.offsets[:-1]
    sizes = polygons.sizes()
    mean = np.add.reduceat(polygons.vertices, starts, axis=0) / sizes[:, None]
    keys = [-mean[:, 2]]
    flat = np.flatnonzero(~polygons.closed)
    owners, first = np.unique(polygons.owner[flat], return_index=True)
    for owner, i in zip(owners.tolist(), flat[first].tolist(), strict=True):
        normal = polygons.normals[i]
        offset = -float(normal @ polygons.shade_points[i])  # plane: normal . x + offset = 0
        if abs(offset) < ON_PLANE_M:
            continue  # seen edge-on: it hides nothing
        distance = (mean @ normal + offset) * np.sign(offset)  # > 0 on the camera's side
        side = np.where(distance > ON_PLANE_M, 2, np.where(distance < -ON_PLANE_M, 0, 1))
        side[polygons.owner == owner] = 1
        keys.append(side)
    # np.lexsort's primary key is the last: the first splitter, then the next, then depth.
    return np.lexsort([keys[0], *keys[:0:-1]])
