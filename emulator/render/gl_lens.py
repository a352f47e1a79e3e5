"""The GL renderer's last pass: the lens and the look, on the GPU, at the camera's size.

The pinhole view (colour, supersampled) is a texture; one full-screen pass at the camera's
resolution reads, per pixel, where its ray falls in that view from the precomputed
distortion map (`DistortionMap`, uploaded once as a float texture), samples the view there
bilinearly (as `cv2.remap` does, which also averages the supersamples; the edges clamp, as
`BORDER_REPLICATE`), then applies veil and vignetting and adds the sensor noise in 8-bit
steps as `underwater.finish` does (the same gain and offset maps, the same noise bank and
window per frame). What is read back is the final image, three channels.
"""

from __future__ import annotations

import moderngl
import numpy as np

from .distortion import DistortionMap
from .gl_device import GLDevice
from .underwater import Backdrop, SensorNoise

# Texture units of the pass's inputs.
PINHOLE_UNIT, MAP_UNIT, LOOK_UNIT, NOISE_UNIT = 0, 1, 2, 3


class LensPass:
    """One camera's lens and look pass: its textures, its target and its read-back."""

    def __init__(
        self,
        gl: GLDevice,
        distortion: DistortionMap,
        pinhole: moderngl.Texture,
        backdrop: Backdrop,
        noise: SensorNoise | None,
    ) -> None:
        ctx = gl.ctx
        self.gl, self.pinhole, self.noise = gl, pinhole, noise
        h, w = distortion.shape
        rays = np.dstack([distortion.map_x, distortion.map_y]).astype("f4")
        self.map = ctx.texture((w, h), 2, rays.tobytes(), dtype="f4")
        self.map.filter = moderngl.NEAREST, moderngl.NEAREST
        self.veil = backdrop.gain_u8 is not None
        look = np.zeros((h, w, 4), np.uint8)
        if self.veil:
            look[..., :3] = backdrop.offset_u8
            look[..., 3] = backdrop.gain_u8[..., 0]  # the gain is grey
        self.look = ctx.texture((w, h), 4, look.tobytes())
        self.look.filter = moderngl.NEAREST, moderngl.NEAREST
        bank = np.zeros((1, 1, 3), np.int16) if noise is None else noise.bank_i16
        self.bank = ctx.texture(
            (bank.shape[1], bank.shape[0]), 3, bank.astype("f2").tobytes(), dtype="f2"
        )
        self.bank.filter = moderngl.NEAREST, moderngl.NEAREST
        self.target = ctx.framebuffer(color_attachments=[ctx.renderbuffer((w, h), components=4)])
        self.shape = (h, w, 3)
        self._size = np.array([pinhole.width, pinhole.height], "f4").tobytes()

    def run(self, time_s: float) -> np.ndarray:
        """The camera's image at ``time_s`` (H, W, 3) uint8 BGR."""
        program = self.gl.lens
        self.pinhole.use(PINHOLE_UNIT)
        self.map.use(MAP_UNIT)
        self.look.use(LOOK_UNIT)
        self.bank.use(NOISE_UNIT)
        program["u_pinhole"].value = PINHOLE_UNIT
        program["u_map"].value = MAP_UNIT
        program["u_look"].value = LOOK_UNIT
        program["u_noise"].value = NOISE_UNIT
        program["u_pinhole_size"].write(self._size)
        program["u_veil"].value = int(self.veil)
        program["u_noisy"].value = int(self.noise is not None)
        if self.noise is not None:
            dy, dx = self.noise.offset(time_s)
            program["u_noise_offset"].value = (dx, dy)
        self.target.use()
        self.gl.ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND)
        self.gl.screen.render(moderngl.TRIANGLES)
        image = np.empty(self.shape, np.uint8)
        self.target.read_into(image, components=3, alignment=1)
        return image
