"""Marine snow's depth test for the GL renderer: which particles nothing nearer hides.

The particles are drawn after the lens onto the camera's image (`MarineSnow.draw`, as the
NumPy renderer draws them), so that a frame where nothing moved reuses its lens-corrected
image. A particle is hidden when its centre lies behind the scene: one GL point per
particle reads the depth buffer at the pinhole pixel of its centre and writes 1 (seen)
or 0 into a one-row target, which is read back (a few hundred bytes).
"""

from __future__ import annotations

import moderngl
import numpy as np

from .gl_device import GLDevice
from .gl_dirty import BANDS

DEPTH_UNIT, STILL_UNIT = 0, 1


class SnowProbe:
    """The depth test of up to ``count`` particles against a pinhole depth texture."""

    def __init__(
        self, gl: GLDevice, count: int, projection: bytes, size: tuple[int, int], band_px: int
    ):
        ctx = self.ctx = gl.ctx
        self.program = gl.snow_probe
        self.count = count
        self.vbo = ctx.buffer(reserve=max(count, 1) * 3 * 4)
        self.vao = ctx.vertex_array(self.program, [(self.vbo, "3f", "in_position")])
        self.target = ctx.framebuffer(color_attachments=[ctx.renderbuffer((max(count, 1), 1), 1)])
        self._uniforms = {
            "u_projection": projection,
            "u_size": np.asarray(size, "f4").tobytes(),
            "u_probes": np.float32(max(count, 1)).tobytes(),
            "u_band_px": np.int32(band_px).tobytes(),
        }
        self._no_bands = np.zeros((BANDS, 2), "i4")

    def unhidden(
        self,
        still: moderngl.Texture,
        points: np.ndarray,
        frame: moderngl.Texture | None = None,
        bands: np.ndarray | None = None,
    ) -> np.ndarray:
        """The (M,) bool mask of camera-frame ``points`` (M, 3), m, in front of the scene:
        its depth is ``frame``'s in the pinhole's dirty ``bands`` (`gl_dirty.Bands`: per
        band of `band_px` rows, the columns x0:x1), ``still``'s elsewhere."""
        n = len(points)
        self.vbo.write(np.ascontiguousarray(points, "f4").tobytes())
        for name, value in self._uniforms.items():
            self.program[name].write(value)
        self.program["u_depth"].value = DEPTH_UNIT
        self.program["u_still_depth"].value = STILL_UNIT
        spans = self._no_bands if bands is None else bands
        self.program["u_bands"].write(np.ascontiguousarray(spans, "i4").tobytes())
        (still if frame is None else frame).use(DEPTH_UNIT)
        still.use(STILL_UNIT)
        self.target.use()
        self.ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND)
        self.vao.render(moderngl.POINTS, vertices=n)
        seen = self.target.read(viewport=(0, 0, n, 1), components=1, alignment=1)
        return np.frombuffer(seen, np.uint8) > 127
