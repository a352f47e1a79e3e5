"""The GL camera renderer: a z-buffered pinhole view on the CPU's OpenGL, then the lens.

Pipeline per frame: the primitives' matrices and colours into one uniform block (their
meshes are uploaded once per scene composition); what has not moved, and the water
behind it, is the still layer (see `StillLayer`), a pinhole view at 2 x 2 samples per
pixel drawn once, colour and depth, and its lens-corrected, veiled image is kept. When
nothing moved, a frame starts from a copy of that image; else what moved is drawn,
depth tested and its solids' far faces culled, over the layer copied in the bands it
can cover (objects lit at their vertices, planes per pixel: Lambert in the lamps' cone
with distance falloff, the seabed's grain, attenuation toward the water colour), those
bands are read back (BGRA) and only the image rectangles they can change
(`gl_dirty.DirtyRegion`) are bent anew and veiled: the calibrated plumb_bob distortion
as `cv2.remap`, which also averages the supersamples, then veil and vignetting as the
NumPy renderer's (`underwater.veil`). Then the marine snow (depth tested through
`gl_snow.SnowProbe`, in the veiled colour) and the sensor noise. With Mesa this runs on
llvmpipe, so it needs no GPU, only EGL (libEGL, libgl1-mesa-dri). ``gpu_lens`` does the
lens and the look in a GL pass instead (`gl_lens`), which costs more on llvmpipe.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import cv2
import moderngl
import numpy as np

from protocol.cameras import CameraCalibration

from .distortion import DistortionMap
from .geometry import MAX_EDGE_M, Primitive
from .gl_device import GLDevice, device
from .gl_dirty import BANDS, DirtyRegion
from .gl_lens import LensPass
from .gl_meshes import composition
from .gl_shaders import MAX_PARTS
from .gl_snow import SnowProbe
from .projection import Lens
from .snow import HALO, MAX_RADIUS_PX, MIN_RADIUS_PX, SNOW_RGB, MarineSnow, snow_bgr
from .texture import Textures, check_textures
from .underwater import (
    LAMP_FALLOFF_DEG,
    LAMP_OUTSIDE,
    SensorNoise,
    UnderwaterLook,
    add_noise,
    backdrop,
    lamp_axis,
    veil,
)

NEAR_M = 0.05  # near clipping plane, camera z
FAR_M = 200.0
SUPERSAMPLE = 2  # pinhole pixels per output pixel along each axis, when antialiased
BACKGROUND_GRID = (48, 36)  # cells of the water's smooth gradient behind the scene
SEDIMENT_NAMES = ("seabed",)  # primitives named so (or "seabed_...") read as sediment
OBJECTS = 0  # `_kind` of the closed solids (boxes, cylinders)
TEXTURED = 3  # `_kind` of a printed plane
TEXTURE_UNIT = 5  # apart from the units the lens pass and the snow probe bind
MAX_ANISOTROPY = 16.0


def _f4(values: Iterable[float] | float) -> bytes:
    return np.asarray(values, dtype="f4").tobytes()


class GLRenderer:
    """Renders one calibrated camera with OpenGL; the same interface as `Renderer`.

    ``look``, ``seed``: as `Renderer` (frames are a pure function of primitives and
    time). ``antialias``: the pinhole view is rendered at `SUPERSAMPLE` x the resolution
    and averaged down (area coverage: edges stay smooth, blob centroids sub-pixel), as
    llvmpipe's multisampling costs several times more. ``max_edge_m`` is accepted for
    the same signature and not needed: straight edges are bent by the lens afterwards.
    ``gpu_lens``: apply the lens and the look as a GL pass (`gl_lens.LensPass`) instead of
    `cv2.remap` and `finish`; on llvmpipe that pass costs several times more CPU than
    OpenCV (its sampling at arbitrary positions is slow), so it is off by default.
    ``textures``: grey images by primitive name; a plane of that name is printed with it
    (trilinear, anisotropic: sharp where the plane is seen at a slant).
    """

    backend = "gl-egl"

    def __init__(
        self,
        calibration: CameraCalibration,
        look: UnderwaterLook | None = None,
        seed: int = 0,
        *,
        antialias: bool = True,
        max_edge_m: float = MAX_EDGE_M,
        supersample: int = SUPERSAMPLE,
        gpu_lens: bool = False,
        textures: Textures | None = None,
    ) -> None:
        self.calibration = calibration
        self.look = look = UnderwaterLook() if look is None else look
        self.seed = seed
        self.antialias = antialias
        self.max_edge_m = max_edge_m
        self.lens = Lens(calibration)
        R, t = calibration.R_base_camera(), calibration.t_base_camera()
        self.T_camera_base = np.eye(4)
        self.T_camera_base[:3, :3] = R.T
        self.T_camera_base[:3, 3] = -R.T @ t
        self.scale = supersample if antialias else 1
        self.distortion = DistortionMap(calibration, supersample=self.scale)
        self.pinhole = self.distortion.pinhole
        self.backdrop = backdrop(look, self.lens, R)
        self.gl: GLDevice = device()
        self._framebuffer()
        lit, water = look.ambient < 1.0, any(b > 0.0 for b in look.attenuation_per_m)
        self._programs = (  # by `_kind`: objects, planes, the seabed
            self.gl.scene_program(lit, water, False, True),
            self.gl.scene_program(lit, water, False, False),
            self.gl.scene_program(lit, water, look.sediment > 0.0, False),
            self.gl.scene_program(lit, water, False, False, True),
        )
        self._textures = {
            name: self._texture(image) for name, image in check_textures(textures).items()
        }
        self._uniforms = self._uniform_values()
        self._background = self._background_vao(R)
        self._snow = MarineSnow(look, self.lens, R, seed) if look.marine_snow else None
        # The image is veiled before the snow is drawn (the still layer's, once): the
        # snow takes the veil's colour at each pixel, as if veiled after it.
        gain, offset = self.backdrop.gain, self.backdrop.offset
        self._veiled_snow = (
            None
            if gain is None or self._snow is None
            else (snow_bgr().astype(np.float32) * gain + offset).reshape(-1, 3)
        )
        if self._snow is not None:
            self._snow_vbo = self.gl.ctx.buffer(reserve=look.marine_snow * 5 * 4)
            self._snow_vao = self.gl.ctx.vertex_array(
                self.gl.snow, [(self._snow_vbo, "3f 2f", "in_position", "in_particle")]
            )
            self._snow_particles = np.column_stack([self._snow.size, self._snow.brightness])
        sigma = look.noise_sigma
        self._noise = (
            SensorNoise(calibration.height, calibration.width, sigma, seed) if sigma > 0 else None
        )
        self._dirty = DirtyRegion(self.distortion, NEAR_M)
        self._no_bands = np.zeros((BANDS, 2), np.int64)
        if self._snow is not None:
            size = (self.pinhole.width, self.pinhole.height)
            projection = self._uniforms["u_projection"]
            band_px = self._dirty.band_px
            self._probe = SnowProbe(self.gl, look.marine_snow, projection, size, band_px)
        self._lens = (
            LensPass(self.gl, self.distortion, self._colour, self.backdrop, self._noise)
            if gpu_lens
            else None
        )

    @property
    def shape(self) -> tuple[int, int, int]:
        """The output image's shape (H, W, 3)."""
        return (self.calibration.height, self.calibration.width, 3)

    def _framebuffer(self) -> None:
        """The frame's target, and the still layer it starts from (`StillLayer`)."""
        ctx, size = self.gl.ctx, (self.pinhole.width, self.pinhole.height)
        # A texture, so that the lens pass samples it (bilinear, clamped at the edges).
        self._colour = colour = ctx.texture(size, 4)
        colour.filter = moderngl.LINEAR, moderngl.LINEAR
        colour.repeat_x = colour.repeat_y = False
        # Depth textures, so that the snow's probe reads them (`gl_snow`).
        self._depth = depth = _depth_texture(ctx, size)
        self._target = ctx.framebuffer(color_attachments=[colour], depth_attachment=depth)
        self._still_depth = _depth_texture(ctx, size)
        still = (ctx.renderbuffer(size, components=4), self._still_depth)
        self._still = ctx.framebuffer(color_attachments=[still[0]], depth_attachment=still[1])
        # When nothing moved, a frame is the still colour under the snow, depth tested
        # against the still depth itself (the snow writes none): only the colour is copied.
        self._still_colour = ctx.framebuffer(color_attachments=[still[0]])
        self._over_still = ctx.framebuffer(color_attachments=[colour], depth_attachment=still[1])
        self._layer = StillLayer()
        self._lensed: np.ndarray | None = None
        # Read back as BGRA: llvmpipe copies four channels, converts three.
        self._pinhole_image = np.empty((self.pinhole.height, self.pinhole.width, 4), np.uint8)
        self._still_pinhole = np.empty_like(self._pinhole_image)
        # The frame's pinhole view on the CPU: the layer's, with the boxes last read over it.
        self._frame_pinhole = np.empty_like(self._pinhole_image)
        self._read_boxes: list[tuple[int, int, int, int]] = []
        self._band_buffer = np.empty((self.pinhole.width * self.pinhole.height, 4), np.uint8)

    def _texture(self, image: np.ndarray) -> moderngl.Texture:
        texture = self.gl.ctx.texture((image.shape[1], image.shape[0]), 1, image.tobytes())
        texture.build_mipmaps()
        texture.filter = moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR
        texture.anisotropy = MAX_ANISOTROPY
        texture.repeat_x = texture.repeat_y = False
        return texture

    def _uniform_values(self) -> dict[str, bytes]:
        """Every uniform of the programs for this camera and look, as raw floats."""
        look, p = self.look, self.pinhole
        cone_inner = math.cos(math.radians(look.light_cone_deg))
        cone_outer = math.cos(math.radians(min(89.0, look.light_cone_deg + LAMP_FALLOFF_DEG)))
        inverse_range2 = 1.0 / look.lamp_range_m**2 if look.lamp_range_m > 0.0 else 0.0
        radii = (MIN_RADIUS_PX * self.scale, MAX_RADIUS_PX * self.scale)
        return {
            "u_water": _f4(look.water_rgb),
            "u_beta_log2": _f4(-np.asarray(look.attenuation_per_m) * math.log2(math.e)),
            "u_light": _f4((look.ambient, inverse_range2)),
            "u_lamp_axis": _f4(lamp_axis(look)),
            "u_cone": _f4((cone_inner, cone_outer, look.light_cone, LAMP_OUTSIDE)),
            "u_sediment": _f4(look.sediment),
            "u_projection": p.projection(NEAR_M, FAR_M).T.astype("f4").tobytes(),  # columns
            "u_snow": _f4((look.attenuation_per_m[1], *radii, HALO)),
            "u_snow_bgr": _f4(SNOW_RGB[::-1]),
            "u_focal": _f4(p.fx),
        }

    def _background_vao(self, R_base_camera: np.ndarray) -> moderngl.VertexArray:
        """The water behind the scene: a grid over the view on the far plane, coloured per
        vertex (brighter toward the surface), as the NumPy renderer's background."""
        nx, ny = BACKGROUND_GRID
        gx, gy = np.meshgrid(np.linspace(-1.0, 1.0, nx + 1), np.linspace(-1.0, 1.0, ny + 1))
        p = self.pinhole
        u = (gx + 1.0) / 2.0 * p.width - 0.5
        v = (gy + 1.0) / 2.0 * p.height - 0.5
        rays = np.stack([(u - p.cx) / p.fx, (v - p.cy) / p.fy, np.ones_like(u)], axis=-1)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        up = R_base_camera.T @ np.array([0.0, 0.0, 1.0])
        brightness = 1.0 + self.look.background_gradient * (rays @ up)
        bgr = np.clip(np.asarray(self.look.water_rgb)[::-1] * brightness[..., None], 0.0, 1.0)
        vertices = np.concatenate([np.stack([gx, gy], axis=-1), bgr], axis=-1)
        quads = np.stack(
            [vertices[:-1, :-1], vertices[:-1, 1:], vertices[1:, 1:], vertices[1:, :-1]], axis=2
        )
        triangles = quads[:, :, [0, 1, 2, 0, 2, 3]].reshape(-1, 5).astype("f4")
        self._background_vbo = self.gl.ctx.buffer(triangles.tobytes())
        return self.gl.ctx.vertex_array(
            self.gl.background, [(self._background_vbo, "2f 3f", "in_position", "in_colour")]
        )

    def _use(self, program: moderngl.Program) -> None:
        for name, value in self._uniforms.items():
            if name in program:
                program[name].write(value)

    def render(self, primitives: Iterable[Primitive], time_s: float = 0.0) -> np.ndarray:
        """The image (H, W, 3) uint8 BGR of ``primitives`` (base frame) at ``time_s`` (s)."""
        primitives = list(primitives)
        parts = self._parts(primitives)
        moving = self._layer.moving(primitives, parts)
        ctx = self.gl.ctx
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.BLEND)
        if self._layer.stale:
            self._draw_still(primitives, parts, ~moving)
        if self._lens is not None:
            return self._gpu_frame(primitives, parts, moving, time_s)
        if self._lensed is None:  # the still layer's lens-corrected image, kept until it changes
            self._lensed = self._lens_corrected(self._still)
        image, bands = self._lensed.copy(), self._no_bands
        if moving.any():  # what moved drawn over the layer, only its bands read and bent
            bands = self._dirty.pinhole_bands(primitives, parts, moving)
            boxes = self._dirty.boxes(bands)
            for box in boxes:
                self.gl.copy_rect(self._target, self._still, box)
            self._draw_scene(primitives, parts, moving)
            self._bend(image, boxes, bands)
        if self._snow is not None:
            probe, still, frame = self._probe, self._still_depth, self._depth
            unhidden = lambda p: probe.unhidden(still, p, frame, bands)  # noqa: E731
            self._snow.draw(image, time_s, self.antialias, unhidden, self._veiled_snow)
        return image if self._noise is None else add_noise(image, self._noise, time_s)

    def _draw_still(
        self, primitives: Sequence[Primitive], parts: np.ndarray, still: np.ndarray
    ) -> None:
        """Draw the still layer anew: the ``still`` primitives and the water behind them."""
        ctx = self.gl.ctx
        self._still.use()
        self._still.clear(depth=1.0)
        self._draw_scene(primitives, parts, still)
        ctx.depth_func = "<="  # the water only where nothing was drawn
        self._background.render(moderngl.TRIANGLES)
        ctx.depth_func = "<"
        self._layer.stale = False
        self._lensed = None  # its lens-corrected image, made when first needed

    def _lens_corrected(self, framebuffer: moderngl.Framebuffer) -> np.ndarray:
        """The still layer through the lens, (H, W, 3) uint8 BGR; its pinhole view is kept,
        and the frame's starts from it."""
        framebuffer.read_into(self._still_pinhole, components=4, alignment=1)
        np.copyto(self._frame_pinhole, self._still_pinhole)
        self._read_boxes = []
        lensed = cv2.cvtColor(self.distortion.apply(self._still_pinhole), cv2.COLOR_BGRA2BGR)
        return veil(lensed, self.backdrop)

    def _bend(self, image: np.ndarray, boxes: list, bands: np.ndarray) -> None:
        """Put the frame's dirty pinhole ``boxes`` (x0, y0, x1, y1: ``bands``' spans)
        through the lens into ``image``, in place: the frame's pinhole view is the still
        layer's with the boxes read back over it, and only the image rectangles their
        taps reach are remapped."""
        frame, still = self._frame_pinhole, self._still_pinhole
        now = {(y0, y1): (x0, x1) for x0, y0, x1, y1 in boxes}
        for x0, y0, x1, y1 in self._read_boxes:  # the last frame's spans: the layer again,
            a, b = now.get((y0, y1), (x1, x1))  # but for the part read anew (same rows)
            for left, right in ((x0, min(x1, a)), (max(x0, b), x1)):
                frame[y0:y1, left:right] = still[y0:y1, left:right]
        for x0, y0, x1, y1 in boxes:  # contiguous reads: llvmpipe's fast path
            drawn = self._band_buffer[: (y1 - y0) * (x1 - x0)].reshape(y1 - y0, x1 - x0, 4)
            self._target.read_into(
                drawn, viewport=(x0, y0, x1 - x0, y1 - y0), components=4, alignment=1
            )
            frame[y0:y1, x0:x1] = drawn
        self._read_boxes = boxes
        for r0, r1, c0, c1 in self._dirty.rects(bands):
            patch = self.distortion.apply_rect(frame, (r0, r1, c0, c1))
            patch = cv2.cvtColor(patch, cv2.COLOR_BGRA2BGR)
            image[r0:r1, c0:c1] = veil(patch, self.backdrop, slice(r0, r1), slice(c0, c1))

    def _gpu_frame(
        self, primitives: Sequence[Primitive], parts: np.ndarray, moving: np.ndarray, time_s: float
    ) -> np.ndarray:
        """The frame with the lens and the look as a GL pass (``gpu_lens``): the snow drawn
        into the pinhole view as point sprites, depth tested per fragment."""
        ctx = self.gl.ctx
        if moving.any():
            ctx.copy_framebuffer(self._target, self._still)  # colour and depth
            target = self._target
            target.use()
            self._draw_scene(primitives, parts, moving)
        else:
            ctx.copy_framebuffer(self._colour, self._still_colour)  # a quarter of the bytes
            target = self._over_still
            target.use()
        if self._snow is not None:
            self._draw_snow(target, time_s)
        return self._lens.run(time_s)

    def pinhole_image(self) -> np.ndarray:
        """The last frame's pinhole view before the lens (h, w, 4) uint8 BGRA (a buffer
        reused from frame to frame)."""
        self._target.read_into(self._pinhole_image, components=4, alignment=1)
        return self._pinhole_image

    def _parts(self, primitives: Sequence[Primitive]) -> np.ndarray:
        """Per primitive: camera <- primitive (4 columns) and the colour, (n, 5, 4) float32."""
        parts = np.zeros((len(primitives), 5, 4), np.float32)
        if not primitives:
            return parts
        poses = np.array([p.pose for p in primitives], dtype=float)
        if poses.shape != (len(primitives), 4, 4):
            shapes = sorted({np.shape(p.pose) for p in primitives})
            raise ValueError(f"a primitive's pose must be a 4x4 transform, got shapes {shapes}")
        parts[:, :4, :] = (self.T_camera_base @ poses).transpose(0, 2, 1)  # columns
        parts[:, 4, :3] = [p.rgb for p in primitives]
        parts[:, 4, 3] = [self._kind(p) for p in primitives]
        return parts

    def _draw_scene(
        self, primitives: Sequence[Primitive], parts: np.ndarray, mask: np.ndarray
    ) -> None:
        """Draw the primitives where the (n,) bool ``mask`` is set."""
        kinds, ctx = parts[:, 4, 3], self.gl.ctx
        # Objects first, the seabed last: what it would shade under them fails the depth test.
        for kind, program in enumerate(self._programs):
            index = np.flatnonzero(mask & (kinds == kind))
            if len(index) == 0:
                continue
            self._use(program)
            if kind == TEXTURED:
                self._draw_printed(primitives, parts, index, program)
                continue
            solid = kind == OBJECTS  # closed: the faces turned away are hidden, not drawn
            (ctx.enable if solid else ctx.disable)(moderngl.CULL_FACE)
            key = composition([primitives[i] for i in index])
            for start in range(0, len(index), MAX_PARTS):  # one call per MAX_PARTS
                self.gl.parts.write(parts[index[start : start + MAX_PARTS]].tobytes())
                self.gl.scene_vao(program, key[start : start + MAX_PARTS]).render()
        ctx.disable(moderngl.CULL_FACE)

    def _draw_printed(
        self,
        primitives: Sequence[Primitive],
        parts: np.ndarray,
        index: np.ndarray,
        program: moderngl.Program,
    ) -> None:
        """Each printed plane on its own: its texture bound, its extent set."""
        self.gl.ctx.disable(moderngl.CULL_FACE)
        program["u_texture"].value = TEXTURE_UNIT
        for i in index.tolist():
            texture = self._textures[primitives[i].name]
            texture.use(TEXTURE_UNIT)
            program["u_texture_size"].write(_f4(primitives[i].size))
            self.gl.parts.write(parts[i : i + 1].tobytes())
            self.gl.scene_vao(program, composition([primitives[i]])).render()

    def _kind(self, primitive: Primitive) -> int:
        """`_kind`, and `TEXTURED` for a plane printed with one of the textures."""
        if primitive.shape == "plane" and primitive.name in self._textures:
            return TEXTURED
        return _kind(primitive)

    def _draw_snow(self, target: moderngl.Framebuffer, time_s: float) -> None:
        ctx = self.gl.ctx
        data = np.column_stack([self._snow.positions(time_s), self._snow_particles])
        self._snow_vbo.write(data.astype("f4").tobytes())
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        target.depth_mask = False  # translucent: they hide nothing
        self._use(self.gl.snow)
        self._snow_vao.render(moderngl.POINTS, vertices=len(data))
        target.depth_mask = True
        ctx.disable(moderngl.BLEND)


class StillLayer:
    """Which primitives stand still, so that they and the water are drawn once.

    A primitive stands still while its shape, size, pose and colour are those of the
    previous frame; the still ones (with the water behind them) are kept drawn, colour
    and depth, and each frame starts from a copy of them. Whenever the set of still
    primitives or any of them changes, the layer is drawn anew (``stale``). The depth
    test makes the result the same as drawing everything at once.
    """

    def __init__(self) -> None:
        self.stale = True
        self._previous: tuple | None = None
        self._still_key: tuple | None = None

    def moving(self, primitives: Sequence[Primitive], parts: np.ndarray) -> np.ndarray:
        """The (n,) bool mask of the primitives that moved since the previous frame."""
        key = composition(primitives)
        previous, self._previous = self._previous, (key, parts.copy())
        if previous is None or previous[0] != key:
            moving = np.zeros(len(primitives), bool)  # nothing to compare with: all still
        else:
            moving = (parts != previous[1]).any(axis=(1, 2))
        still = np.flatnonzero(~moving)
        still_key = (key, tuple(still.tolist()), parts[still].tobytes())
        if still_key != self._still_key:
            self._still_key = still_key
            self.stale = True
        return moving


def _depth_texture(ctx: moderngl.Context, size: tuple[int, int]) -> moderngl.Texture:
    texture = ctx.depth_texture(size)
    texture.compare_func = ""  # read as depth values, not compared
    texture.filter = moderngl.NEAREST, moderngl.NEAREST
    return texture


def _kind(primitive: Primitive) -> int:
    """0 (`OBJECTS`): a closed solid, lit at its vertices; 1: a plane, lit per pixel (one
    large quad); 2: the seabed, a plane with grain (named in `SEDIMENT_NAMES`)."""
    if primitive.shape != "plane":
        return OBJECTS
    name = primitive.name
    return 2 if any(name == n or name.startswith(f"{n}_") for n in SEDIMENT_NAMES) else 1
