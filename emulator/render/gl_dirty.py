"""Where a frame can differ from the still layer's: the regions to draw, read and bend anew.

A frame is the still layer with the moved primitives drawn over it, so its pinhole view
differs from the layer's only where the moved primitives project, and its lens-corrected
image only at pixels whose bilinear taps fall there. The pinhole view is cut into
`BANDS` horizontal bands; per band, `DirtyRegion.pinhole_bands` finds the columns the
moved primitives can cover (the convex hulls of their bounding boxes' projections, on a
grid of cells, one cell of margin all round). A long arm across the view covers a
staircase of short spans, a fraction of its bounding rectangle. `DirtyRegion.rects`
then finds, per band of `IMAGE_BAND_PX` image rows, the columns whose taps can reach
those spans; outside them the frame is the layer's lens-corrected image.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np

from .distortion import DistortionMap
from .geometry import Primitive
from .gl_meshes import triangles

BANDS = 32  # horizontal bands of the pinhole view (the snow's probe takes them as uniforms)
CELL_PX = 8  # width of a cell of the pinhole's grid, px
STEP_PX = 4  # the map's decimation for the search
IMAGE_BAND_PX = 4 * STEP_PX  # image rows per rectangle to bend
TAP_PX = 1.0  # bilinear taps reach one pixel beyond a sample
HULL_SHIFT = 4  # fixed-point bits of the hull's cell coordinates
MERGE_AREA = 1.15  # neighbouring rectangles are bent as one up to this much more area

_NEIGHBOURS = np.ones((3, 3), np.uint8)  # a dilation by one cell

Rect = tuple[int, int, int, int]  # image rows r0:r1, columns c0:c1
Bands = np.ndarray  # (BANDS, 2) int: per band of the pinhole, its dirty columns x0:x1


class DirtyRegion:
    """The pinhole spans and image rectangles a set of moved primitives can change, for
    one camera."""

    def __init__(self, distortion: DistortionMap, near_m: float) -> None:
        self.pinhole, self.near_m = distortion.pinhole, near_m
        self.shape = distortion.shape
        self.band_px = math.ceil(self.pinhole.height / BANDS)
        self.cells = (BANDS, math.ceil(self.pinhole.width / CELL_PX))  # rows, columns
        mx, my = distortion.map_x, distortion.map_y
        # Largest step of the map between neighbouring pixels (pinhole px per image px):
        # any pixel lies within this many pinhole px of its nearest coarse sample.
        gradient = max(
            np.abs(np.diff(mx, axis=0)).max(),
            np.abs(np.diff(mx, axis=1)).max(),
            np.abs(np.diff(my, axis=0)).max(),
            np.abs(np.diff(my, axis=1)).max(),
        )
        reach = float(gradient) * STEP_PX * math.sqrt(2.0) + TAP_PX
        # A coarse sample's taps reach this many cells around its own.
        reach_cells = (2 * math.ceil(reach / self.band_px) + 1, 2 * math.ceil(reach / CELL_PX) + 1)
        self._reach_kernel = np.ones(reach_cells, np.uint8)
        coarse_x, coarse_y = mx[::STEP_PX, ::STEP_PX], my[::STEP_PX, ::STEP_PX]
        self._coarse_shape = coarse_x.shape
        self._coarse_cell = np.ravel_multi_index(  # each coarse sample's cell, flat
            (
                np.clip(coarse_y // self.band_px, 0, self.cells[0] - 1).astype(np.intp),
                np.clip(coarse_x // CELL_PX, 0, self.cells[1] - 1).astype(np.intp),
            ),
            self.cells,
        ).ravel()

    def pinhole_bands(
        self, primitives: Sequence[Primitive], parts: np.ndarray, moved: np.ndarray
    ) -> Bands:
        """Per band of the pinhole view, the columns x0:x1 the ``moved`` primitives can
        cover (x0 == x1: none; every column of every band when one of them reaches the
        near plane)."""
        cells = self._cells(primitives, parts, np.flatnonzero(moved))
        bands = np.zeros((BANDS, 2), np.int64)
        if cells is None:
            bands[:, 1] = self.pinhole.width
            return bands
        rows = cells.any(axis=1)
        first = cells.argmax(axis=1)
        last = cells.shape[1] - cells[:, ::-1].argmax(axis=1)
        bands[rows, 0] = first[rows] * CELL_PX
        bands[rows, 1] = np.minimum(last[rows] * CELL_PX, self.pinhole.width)
        return bands

    def boxes(self, bands: Bands) -> list[tuple[int, int, int, int]]:
        """Pinhole pixels x0, y0, x1, y1 (exclusive) holding every band's dirty span: one
        box per run of bands, neighbours joined where that adds little area
        (`MERGE_AREA`), since each box costs a copy and a read-back of its own."""
        boxes: list[list[int]] = []
        needed: list[int] = []  # per box, the area of its bands' own spans
        height = self.pinhole.height
        for band in np.flatnonzero(bands[:, 1] > bands[:, 0]).tolist():
            x0, x1 = int(bands[band, 0]), int(bands[band, 1])
            y0 = band * self.band_px
            y1 = min(y0 + self.band_px, height)
            area = (x1 - x0) * (y1 - y0)
            if boxes and boxes[-1][3] == y0:
                p0, q0, p1, _ = boxes[-1]
                joined = (min(p0, x0), max(p1, x1))
                if (y1 - q0) * (joined[1] - joined[0]) <= MERGE_AREA * (needed[-1] + area):
                    boxes[-1] = [joined[0], q0, joined[1], y1]
                    needed[-1] += area
                    continue
            boxes.append([x0, y0, x1, y1])
            needed.append(area)
        return [(x0, y0, x1, y1) for x0, y0, x1, y1 in boxes]

    def rects(self, bands: Bands) -> list[Rect]:
        """Image rectangles that hold every pixel whose bilinear taps can fall in the
        pinhole's dirty ``bands``: one per band of `IMAGE_BAND_PX` rows that has any,
        neighbours joined where that adds little area (`MERGE_AREA`)."""
        columns = np.arange(self.cells[1])
        first, end = bands[:, :1] // CELL_PX, -(-bands[:, 1:] // CELL_PX)  # cells x0:x1 reach
        cells = ((columns >= first) & (columns < end)).astype(np.uint8)
        cells = cv2.dilate(cells, self._reach_kernel)
        hit = cells.ravel().take(self._coarse_cell).reshape(self._coarse_shape)
        # A pixel's nearest coarse samples are within one step: widen the hits by one.
        hit = cv2.dilate(hit, _NEIGHBOURS)
        rows_per_rect = IMAGE_BAND_PX // STEP_PX
        pad = -len(hit) % rows_per_rect
        hit = np.pad(hit, ((0, pad), (0, 0))).reshape(-1, rows_per_rect, hit.shape[1]).any(axis=1)
        h, w = self.shape
        first = hit.argmax(axis=1) * STEP_PX
        last = np.minimum(w, (hit.shape[1] - hit[:, ::-1].argmax(axis=1)) * STEP_PX)
        rects: list[Rect] = []
        needed: list[int] = []  # per rectangle, the area of its bands' own rectangles
        for k in np.flatnonzero(hit.any(axis=1)).tolist():
            r0, r1, c0, c1 = k * IMAGE_BAND_PX, min(h, (k + 1) * IMAGE_BAND_PX), first[k], last[k]
            area = (r1 - r0) * (c1 - c0)
            if rects and rects[-1][1] == r0:  # joined to the rectangle above when that adds
                p0, _, q0, q1 = rects[-1]  # little area: each rectangle costs OpenCV calls
                joined = (min(q0, c0), max(q1, c1))
                if (r1 - p0) * (joined[1] - joined[0]) <= MERGE_AREA * (needed[-1] + area):
                    rects[-1], needed[-1] = (p0, r1, *joined), needed[-1] + area
                    continue
            rects.append((r0, r1, c0, c1))
            needed.append(area)
        return [(r0, r1, int(c0), int(c1)) for r0, r1, c0, c1 in rects]

    def _cells(
        self, primitives: Sequence[Primitive], parts: np.ndarray, index: np.ndarray
    ) -> np.ndarray | None:
        """The grid's cells (bands x columns, bool) the primitives' bounding boxes cover,
        with a cell of margin, or None if one reaches the near plane (its projection is
        unbounded)."""
        cells = np.zeros(self.cells, np.uint8)
        if len(index) == 0:
            return cells.astype(bool)
        local = np.stack([_box_corners(primitives[i].shape, _size(primitives[i])) for i in index])
        matrices = parts[index, :4, :].astype(float)  # rows: the columns of camera <- part
        points = local @ matrices[:, :3, :3] + matrices[:, None, 3, :3]
        if (points[..., 2] <= self.near_m).any():
            return None
        uv = self.pinhole.project(points.reshape(-1, 3)).reshape(len(index), 8, 2)
        scale = np.array([1.0 / CELL_PX, 1.0 / self.band_px]) * (1 << HULL_SHIFT)
        for corners in uv:
            hull = cv2.convexHull(np.round(corners * scale).astype(np.int32))
            cv2.fillConvexPoly(cells, hull, 1, cv2.LINE_8, HULL_SHIFT)
        # Cells the hulls only graze are left out of the fill: one cell of margin.
        return cv2.dilate(cells, _NEIGHBOURS).astype(bool)


def _size(primitive: Primitive) -> tuple[float, ...]:
    return tuple(float(s) for s in primitive.size)


@lru_cache(maxsize=1024)
def _box_corners(shape: str, size: tuple[float, ...]) -> np.ndarray:
    """The 8 corners (8, 3) of a primitive's bounding box in its own frame, m."""
    positions, _ = triangles(shape, size)
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    corners = np.array(np.meshgrid(*zip(lo, hi, strict=True)), float).reshape(3, -1).T
    corners.setflags(write=False)
    return corners
