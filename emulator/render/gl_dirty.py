"""Where a frame can differ from the still layer's: the image region to bend anew.

A frame is the still layer with the moved primitives drawn over it, so its pinhole view
differs from the layer's only inside the moved primitives' projected bounding boxes, and
its lens-corrected image only at pixels whose bilinear taps fall there. `DirtyRegion`
finds a rectangle of the camera's image that holds all those pixels; outside it the
frame is the layer's lens-corrected image, inside it `cv2.remap` runs on the frame's view.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .distortion import DistortionMap
from .geometry import Primitive
from .gl_meshes import triangles

STEP_PX = 4  # the map's decimation for the search
TAP_PX = 1.0  # bilinear taps reach one pixel beyond a sample

Rect = tuple[int, int, int, int]  # image rows r0:r1, columns c0:c1
Box = tuple[int, int, int, int]  # pinhole pixels x0:x1, y0:y1


class DirtyRegion:
    """The image rectangle a set of moved primitives can change, for one camera."""

    def __init__(self, distortion: DistortionMap, near_m: float) -> None:
        self.pinhole, self.near_m = distortion.pinhole, near_m
        self.shape = distortion.shape
        mx, my = distortion.map_x, distortion.map_y
        self._coarse_x = mx[::STEP_PX, ::STEP_PX]
        self._coarse_y = my[::STEP_PX, ::STEP_PX]
        # Largest step of the map between neighbouring pixels (pinhole px per image px):
        # any pixel lies within this many pinhole px of its nearest coarse sample.
        gradient = max(
            np.abs(np.diff(mx, axis=0)).max(),
            np.abs(np.diff(mx, axis=1)).max(),
            np.abs(np.diff(my, axis=0)).max(),
            np.abs(np.diff(my, axis=1)).max(),
        )
        self._reach = float(gradient) * STEP_PX * math.sqrt(2.0) + TAP_PX

    def pinhole_box(
        self, primitives: Sequence[Primitive], parts: np.ndarray, moved: np.ndarray
    ) -> Box:
        """The pinhole pixels x0:x1, y0:y1 that the ``moved`` primitives can cover (their
        bounding boxes' projection and a pixel of rounding; the whole view when one of
        them reaches the near plane)."""
        width, height = self.pinhole.width, self.pinhole.height
        box = self._projected_box(primitives, parts, np.flatnonzero(moved))
        if box is None:
            return 0, 0, width, height
        x0, y0, x1, y1 = box
        return (
            int(np.clip(math.floor(x0) - 1, 0, width)),
            int(np.clip(math.floor(y0) - 1, 0, height)),
            int(np.clip(math.ceil(x1) + 2, 0, width)),
            int(np.clip(math.ceil(y1) + 2, 0, height)),
        )

    def rect(self, box: Box) -> Rect:
        """The image rectangle that holds every pixel whose bilinear taps can fall in the
        pinhole ``box`` (pixels x0:x1, y0:y1)."""
        h, w = self.shape
        x0, y0, x1, y1 = box
        r = self._reach
        hit = (
            (self._coarse_x >= x0 - r)
            & (self._coarse_x <= x1 + r)
            & (self._coarse_y >= y0 - r)
            & (self._coarse_y <= y1 + r)
        )
        rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
        if len(rows) == 0:
            return 0, 0, 0, 0
        r0, r1 = max(0, (rows[0] - 1) * STEP_PX), min(h, (rows[-1] + 1) * STEP_PX + 1)
        c0, c1 = max(0, (cols[0] - 1) * STEP_PX), min(w, (cols[-1] + 1) * STEP_PX + 1)
        return r0, r1, c0, c1

    def _projected_box(
        self, primitives: Sequence[Primitive], parts: np.ndarray, index: np.ndarray
    ) -> tuple[float, float, float, float] | None:
        """The pinhole-pixel box (x0, y0, x1, y1) of the primitives' bounding boxes, or None
        if one reaches the near plane (its projection is unbounded)."""
        corners = []
        for i in index.tolist():
            p = primitives[i]
            positions, _ = triangles(p.shape, tuple(float(s) for s in p.size))
            lo, hi = positions.min(axis=0), positions.max(axis=0)
            local = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(3, -1).T
            matrix = parts[i, :4, :].T.astype(float)  # camera <- primitive
            corners.append(local @ matrix[:3, :3].T + matrix[:3, 3])
        points = np.concatenate(corners)
        if (points[:, 2] <= self.near_m).any():
            return None
        uv = self.pinhole.project(points)
        return uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()
