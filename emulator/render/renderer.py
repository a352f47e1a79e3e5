"""The synthetic underwater camera: primitives in the base frame -> one BGR image.

Pipeline per frame: tessellated primitives (cached per shape and size) moved to the camera
frame; solids' back faces culled; polygons outside the view dropped and those leaving it
clipped (near plane z = 0.05 m, sides just outside the image, where the lens model is
still valid); all vertices projected in one vectorised call with the true plumb_bob
distortion; colours shaded and attenuated per polygon; painter's algorithm (far to near by
mean camera depth, plane primitives acting as BSP splitters) with antialiased
``cv2.fillConvexPoly`` at 1/16 px vertex precision; then marine snow, the precomputed veil
and vignetting maps, and sensor noise.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from protocol.cameras import CameraCalibration

from .geometry import MAX_EDGE_M, Polygons, Primitive, cull_back_faces, to_camera
from .order import paint_order
from .projection import Lens, clip_to_view
from .snow import MarineSnow
from .texture import TexturedPlanes, Textures
from .underwater import SensorNoise, UnderwaterLook, backdrop, finish, shade

SHIFT = 4  # fixed-point bits of vertex coordinates handed to OpenCV: 1/16 px


class Renderer:
    """Renders one calibrated camera.

    ``look``: the underwater look (default: ``UnderwaterLook()``; ``UnderwaterLook.plain()``
    for exact flat colours). ``seed``: marine snow and sensor noise, so that a frame is a
    pure function of (primitives, time_s). ``antialias``: LINE_AA edges, which also make
    blob centroids sub-pixel accurate (plain fills snap vertices to whole pixels).
    ``max_edge_m``: tessellation, the longest polygon edge. ``textures``: grey images by
    primitive name; a plane of that name is printed with it (`texture.TexturedPlanes`,
    drawn after the polygons).
    """

    def __init__(
        self,
        calibration: CameraCalibration,
        look: UnderwaterLook | None = None,
        seed: int = 0,
        *,
        antialias: bool = True,
        max_edge_m: float = MAX_EDGE_M,
        textures: Textures | None = None,
    ) -> None:
        self.calibration = calibration
        self.look = UnderwaterLook() if look is None else look
        self.seed = seed
        self.antialias = antialias
        self.max_edge_m = max_edge_m
        self.lens = Lens(calibration)
        R, t = calibration.R_base_camera(), calibration.t_base_camera()
        self.T_camera_base = np.eye(4)
        self.T_camera_base[:3, :3] = R.T
        self.T_camera_base[:3, 3] = -R.T @ t
        self.backdrop = backdrop(self.look, self.lens, R)
        self._printed = TexturedPlanes(calibration, self.look, textures or {})
        self._snow = MarineSnow(self.look, self.lens, R, seed) if self.look.marine_snow else None
        sigma = self.look.noise_sigma
        self._noise = (
            SensorNoise(calibration.height, calibration.width, sigma, seed) if sigma > 0 else None
        )

    @property
    def shape(self) -> tuple[int, int, int]:
        """The output image's shape (H, W, 3)."""
        return (self.calibration.height, self.calibration.width, 3)

    def render(self, primitives: Iterable[Primitive], time_s: float = 0.0) -> np.ndarray:
        """The image (H, W, 3) uint8 BGR of ``primitives`` (base frame) at ``time_s`` (s)."""
        image = self.backdrop.background.copy()
        primitives = list(primitives)
        printed = self._printed.textures
        solids = [p for p in primitives if not (p.shape == "plane" and p.name in printed)]
        polygons = to_camera(solids, self.T_camera_base, self.max_edge_m)
        polygons = clip_to_view(cull_back_faces(polygons), self.lens)
        if polygons.count:
            self._fill(image, polygons)
        if len(solids) < len(primitives):
            self._printed.draw(image, primitives, self.T_camera_base)
        if self._snow is not None:
            self._snow.draw(image, time_s, self.antialias)
        return finish(image, self.backdrop, self._noise, time_s)

    def _fill(self, image: np.ndarray, polygons: Polygons) -> None:
        """Paint the polygons far to near (`paint_order`), flat-shaded."""
        pixels = self.lens.project(polygons.vertices)
        fixed = np.round(pixels * (1 << SHIFT)).astype(np.int32)
        colours = shade(self.look, polygons.rgb, polygons.normals, polygons.shade_points)
        colours = colours.tolist()
        offsets = polygons.offsets.tolist()
        line = cv2.LINE_AA if self.antialias else cv2.LINE_8
        fill = cv2.fillConvexPoly
        for i in paint_order(polygons).tolist():
            fill(image, fixed[offsets[i] : offsets[i + 1]], colours[i], line, SHIFT)
