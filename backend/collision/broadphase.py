"""Cheap lower bounds of every pair's distance at once, so coal only measures the few pairs
that can matter.

Each arm solid is covered by spheres of one radius (`solids.covering_spheres`); every
other solid is enclosed in its box (a cylinder's bounding box; a half-space as a box
reaching far below its surface). The smallest distance of A's sphere centres from B's
box, less the spheres' radius, bounds the pair's distance from below: for an obstacle
pair A is the arm's solid, for two arm solids A is the one further out along the chain.
When a bound is positive the pair is apart by at least that much; when it is zero or
negative the pair may touch, and only coal can say how deep.

Boxes, unlike spheres, have flat ends: a finger coming at a wrist link end-on is bounded
within millimetres, where the wrist's spheres would overshoot its end by 0.6 of its
radius.

It is a fixed dozen or so array operations per posture, whatever the number of pairs
(coal's ~3 us per pair from Python would not keep a full query under 100 us), shaped for
what is cheap in NumPy on arrays this small: matrix products (homogeneous coordinates,
so a product also shifts; a 0/1 matrix sums each box's three axes), element-wise
operations on whole arrays of one shape (no broadcast of a column, no reduction along a
short axis, no 2-D gather: each costs several times the arithmetic), and one 1-D
`reduceat` for the minimum over each body's spheres. With one radius per body, the
square root and the radius come after that minimum, on the small table.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from . import solids
from .arm import BASE_FRAME, ArmBody
from .scene import SceneSolid

HALF_SPACE_DEPTH_M = 1000.0
"""A half-space's box: this deep and this wide (each way) from the surface point, so
within the arm's reach its distance is the height above the surface."""


def _rows(matrices: list, width: int) -> np.ndarray:
    return np.array(matrices, dtype=float).reshape(-1, width)


def _scene_box(solid: SceneSolid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rotation, centre, half) of an obstacle's box in the base frame."""
    if not solid.is_half_space:
        return solid.rotation, solid.centre, solid.half
    z = solid.normal
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z])
    centre = (solid.offset - HALF_SPACE_DEPTH_M) * z
    return rotation, centre, np.full(3, HALF_SPACE_DEPTH_M)


class BroadPhase:
    """Lower bounds for a fixed list of pairs, in the order given: (body index, scene
    index) pairs, then (near body index, far body index) pairs. Bodies ride on `frames`
    chain frames (`ArmBody.frame`); bodies on the base frame never move. Holds buffers
    reused by every posture: not to be shared between threads."""

    def __init__(
        self,
        bodies: Sequence[ArmBody],
        scene: Sequence[SceneSolid],
        obstacle_pairs: Sequence[tuple[int, int]],
        self_pairs: Sequence[tuple[int, int]],
        frames: int,
    ) -> None:
        self._covers(bodies, frames)
        boxed = sorted({near for near, _ in self_pairs})
        rows = self._boxes([bodies[k] for k in boxed], scene, frames)
        row_of = dict(zip(boxed, rows, strict=True))
        # Squared gaps come as a (boxes, spheres) table; one segment per (box, body).
        spheres, count = len(self._radius_of_sphere), len(bodies)
        self._segments = (np.arange(self._box_count)[:, None] * spheres + self._starts).ravel()
        index = [k * count + b for b, k in obstacle_pairs]
        index += [row_of[near] * count + far for near, far in self_pairs]
        self._index = np.array(index, dtype=int)
        self._pair_radius = np.array(
            [self._body_radius[b] for b, _ in obstacle_pairs]
            + [self._body_radius[far] for _, far in self_pairs]
        )
        self._outside = np.zeros((3 * self._box_count, spheres))
        self._half = np.repeat(self._half_rows, spheres, axis=1)
        self._squared = np.zeros((self._box_count, spheres))
        self._axis_sum = np.kron(np.eye(self._box_count), np.ones((1, 3)))

    def _covers(self, bodies: Sequence[ArmBody], frames: int) -> None:
        """Sphere centres = [frame 0 | frame 1 | ...] (4, 4 frames, homogeneous) @ columns
        holding each sphere's point in its body's frame, in that frame's four rows."""
        covers = [solids.covering_spheres(b.shape, b.size) for b in bodies]
        counts = [len(r) for _, r in covers]
        self._radius_of_sphere = np.concatenate([r for _, r in covers])
        self._body_radius = [float(r.max()) for _, r in covers]
        self._starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        spheres = len(self._radius_of_sphere)
        self._points = np.zeros((4 * frames, spheres))
        self._slides = np.zeros((4 * frames, spheres))  # per metre of jaw travel
        for body, (centres, _), first in zip(bodies, covers, self._starts, strict=True):
            rows = slice(4 * body.frame, 4 * body.frame + 3)
            columns = slice(first, first + len(centres))
            self._points[rows, columns] = (centres @ body.rotation.T + body.offset).T
            self._points[4 * body.frame + 3, columns] = 1.0
            self._slides[rows, columns] = body.jaw_direction[:, None]
        self._slide = bool(self._slides.any())
        self._points_at: tuple[float, np.ndarray] = (0.0, self._points)
        self._side_by_side = np.zeros((4, 4 * frames))
        self._side_by_side[3, 3::4] = 1.0  # picks each sphere's homogeneous 1

    def _boxes(
        self, boxed: Sequence[ArmBody], scene: Sequence[SceneSolid], frames: int
    ) -> list[int]:
        """Box rows: the scene's and the base's (fixed), then moving bodies' (as `boxed`
        lists them); returns the `boxed` bodies' rows.

        A point's coordinates in a box are [R^T | -R^T c] (p, 1), three rows per box. A
        moving body's rows are its own in its frame, [Rb^T | -Rb^T ob], times its frame's
        inverse [F^T | -F^T t]: `_turn` picks and turns the frames' inverse rows.
        """
        fixed = [_scene_box(s) for s in scene]
        fixed += [
            (b.rotation, b.offset, solids.half_extents(b.shape, b.size))
            for b in boxed
            if b.frame == BASE_FRAME
        ]
        moving = [b for b in boxed if b.frame != BASE_FRAME]
        self._box_count = len(fixed) + len(moving)
        self._rows = np.zeros((3 * self._box_count, 4))
        for k, (rotation, centre, _) in enumerate(fixed):
            self._rows[3 * k : 3 * k + 3, :3] = rotation.T
            self._rows[3 * k : 3 * k + 3, 3] = -rotation.T @ centre
        self._moving_rows = slice(3 * len(fixed), 3 * self._box_count)
        self._turn = np.zeros((3 * len(moving), 3 * frames))
        for k, body in enumerate(moving):
            self._turn[3 * k : 3 * k + 3, 3 * body.frame : 3 * body.frame + 3] = body.rotation.T
        self._own = np.zeros((3 * len(moving), 4))
        self._own[:, 3] = -np.array([b.rotation.T @ b.offset for b in moving]).reshape(-1)
        self._own_slide = np.zeros((3 * len(moving), 4))
        self._own_slide[:, 3] = -np.array([b.rotation.T @ b.jaw_direction for b in moving]).reshape(
            -1
        )
        self._slide_boxes = bool(self._own_slide.any())
        half = [h for _, _, h in fixed] + [solids.half_extents(b.shape, b.size) for b in moving]
        self._half_rows = _rows(half, 1)
        self._inverse = np.zeros((frames, 3, 4))
        rows = iter(range(len(scene), self._box_count))
        on_base = {id(b): next(rows) for b in boxed if b.frame == BASE_FRAME}
        on_chain = {id(b): next(rows) for b in moving}
        return [on_base.get(id(b), on_chain.get(id(b))) for b in boxed]

    def sphere_centres(self, frames: np.ndarray, jaw_m: float) -> np.ndarray:
        """(4, spheres) cover centres, base frame, homogeneous (last row ones), for chain
        frames (frames, 3, 4)."""
        jaw, points = self._points_at
        if self._slide and jaw != jaw_m:
            points = self._points + jaw_m * self._slides
            self._points_at = (jaw_m, points)
        self._side_by_side[:3] = frames.transpose(1, 0, 2).reshape(3, -1)
        return self._side_by_side @ points

    def _box_rows(self, frames: np.ndarray, jaw_m: float) -> np.ndarray:
        """(3 boxes, 4) rows taking a homogeneous point to each box's coordinates."""
        rows = self._rows
        if len(self._turn):
            inverse = self._inverse
            turn = frames[:, :, :3].transpose(0, 2, 1)
            inverse[:, :, :3] = turn
            np.matmul(turn, frames[:, :, 3:], out=inverse[:, :, 3:])
            inverse[:, :, 3:] *= -1.0
            moving = rows[self._moving_rows]
            np.matmul(self._turn, inverse.reshape(-1, 4), out=moving)
            moving += self._own
            if self._slide_boxes and jaw_m != 0.0:
                moving += jaw_m * self._own_slide
        return rows

    def lower_bounds(self, frames: np.ndarray, jaw_m: float) -> np.ndarray:
        """(pairs,) lower bounds of the pairs' distances (m), in the constructor's order."""
        if not len(self._index):
            return np.zeros(0)
        centres = self.sphere_centres(frames, jaw_m)
        outside = np.matmul(self._box_rows(frames, jaw_m), centres, out=self._outside)
        np.abs(outside, out=outside)
        outside -= self._half
        np.maximum(outside, 0.0, out=outside)
        outside *= outside
        squared = np.matmul(self._axis_sum, outside, out=self._squared)
        nearest = np.minimum.reduceat(squared.ravel(), self._segments).take(self._index)
        return np.sqrt(nearest, out=nearest) - self._pair_radius
