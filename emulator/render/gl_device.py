"""One OpenGL context per process (EGL, no display), its programs and its vertex buffers.

The context is made on first use, in the process that renders: the camera process
creates it in its render factory, never its parent. Every `GLRenderer` of the process
shares it, with its three programs and the uploaded scene layouts (one vertex buffer
per scene composition and program, see `gl_meshes.layout`); all GL calls come from one thread.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
from collections import OrderedDict
from typing import Any

import moderngl
import numpy as np

from . import gl_shaders as shaders
from .gl_meshes import Composition, layout

GL_VERSION = 330
GL_READ_FRAMEBUFFER, GL_DRAW_FRAMEBUFFER = 0x8CA8, 0x8CA9
GL_COLOR_BUFFER_BIT, GL_DEPTH_BUFFER_BIT, GL_NEAREST = 0x4000, 0x100, 0x2600
MAX_LAYOUTS = 16  # scene compositions kept uploaded (the emulator's scene has one)
# llvmpipe's rasteriser threads (``LP_NUM_THREADS``, unless the environment sets it; its
# own default follows the core count): a camera frame's draw is small, and on the rig's
# two cores, shared with the emulator and a browser, two threads measured no faster.
RASTER_THREADS_ENV, RASTER_THREADS = "LP_NUM_THREADS", "1"

_lock = threading.Lock()
_device: GLDevice | None = None


class GLDevice:
    """The process's GL context and what all renderers share on it."""

    def __init__(self) -> None:
        os.environ.setdefault(RASTER_THREADS_ENV, RASTER_THREADS)  # read as the driver loads
        self.ctx = moderngl.create_standalone_context(backend="egl", require=GL_VERSION)
        ctx = self.ctx
        self._scene_programs: dict[tuple[bool, ...], moderngl.Program] = {}
        self.background = self._program(shaders.BACKGROUND_VERTEX, shaders.BACKGROUND_FRAGMENT)
        self.snow = self._program(shaders.SNOW_VERTEX, shaders.SNOW_FRAGMENT)
        self.snow_probe = self._program(shaders.SNOW_PROBE_VERTEX, shaders.SNOW_PROBE_FRAGMENT)
        self.lens = self._program(shaders.LENS_VERTEX, shaders.LENS_FRAGMENT)
        # One triangle that covers the whole viewport: the lens pass's fragments.
        self._screen_vbo = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], "f4").tobytes())
        self.screen = ctx.vertex_array(self.lens, [(self._screen_vbo, "2f", "in_position")])
        self._layouts: OrderedDict[tuple, tuple[Any, Any]] = OrderedDict()
        # The primitives' matrices and colours (5 vec4 each): a uniform block, since a
        # texture fetch per vertex costs llvmpipe more than the rest of the vertex stage.
        self.parts = ctx.buffer(reserve=5 * 16 * shaders.MAX_PARTS)
        self.parts.bind_to_uniform_block(0)
        ctx.enable(moderngl.PROGRAM_POINT_SIZE)
        # The projection puts image row v at GL's row v, a mirror: faces that wind
        # counter-clockwise seen from outside (`gl_meshes`) wind clockwise in the window.
        ctx.front_face = "cw"
        self._blit = _gl_blit()

    def copy_rect(
        self, dst: moderngl.Framebuffer, src: moderngl.Framebuffer, box: tuple[int, int, int, int]
    ) -> None:
        """Copy colour and depth of pixels x0:x1, y0:y1 (``box``) from ``src`` to ``dst``
        (moderngl copies whole framebuffers only). Leaves ``dst`` bound."""
        x0, y0, x1, y1 = box
        bind, blit = self._blit
        bind(GL_READ_FRAMEBUFFER, src.glo)
        bind(GL_DRAW_FRAMEBUFFER, dst.glo)
        blit(x0, y0, x1, y1, x0, y0, x1, y1, GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT, GL_NEAREST)
        dst.use()  # and moderngl's idea of the bound framebuffer with it

    def _program(self, vertex: str, fragment: str) -> moderngl.Program:
        """A program from two of `gl_shaders`' sources."""
        return self.ctx.program(
            vertex_shader=shaders.source(vertex), fragment_shader=shaders.source(fragment)
        )

    def scene_program(
        self, lit: bool, water: bool, sediment: bool, vertex_light: bool, textured: bool = False
    ) -> moderngl.Program:
        """The scene's program with these features (`gl_shaders.scene_program`), cached."""
        key = (lit, water, sediment, vertex_light, textured)
        program = self._scene_programs.get(key)
        if program is None:
            vertex, fragment = shaders.scene_program(*key)
            program = self.ctx.program(vertex_shader=vertex, fragment_shader=fragment)
            program["Parts"].binding = 0
            self._scene_programs[key] = program
        return program

    @property
    def name(self) -> str:
        """What renders: the GL renderer string (llvmpipe for Mesa's CPU rasteriser)."""
        info = self.ctx.info
        return f"{info['GL_RENDERER']}, OpenGL {info['GL_VERSION']}"

    def scene_vao(self, program: moderngl.Program, composition: Composition) -> Any:
        """The vertex array of a scene composition for ``program``, uploaded on first use."""
        key = (program.glo, composition)
        entry = self._layouts.get(key)
        if entry is not None:
            self._layouts.move_to_end(key)
            return entry[0]
        vbo = self.ctx.buffer(layout(composition).tobytes())
        attributes = [a for a in ("in_position", "in_normal", "in_part") if a in program]
        formats = {"in_position": "3f", "in_normal": "3f", "in_part": "1i"}
        content = " ".join(formats[a] if a in attributes else formats[a][0] + "x4" for a in formats)
        vao = self.ctx.vertex_array(program, [(vbo, content, *attributes)])
        self._layouts[key] = (vao, vbo)
        if len(self._layouts) > MAX_LAYOUTS:
            _, (old_vao, old_vbo) = self._layouts.popitem(last=False)
            old_vao.release()
            old_vbo.release()
        return vao


def _gl_blit() -> tuple[Any, Any]:
    """glBindFramebuffer and glBlitFramebuffer of the current EGL context."""
    egl = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    functions = []
    for name, signature in (
        (b"glBindFramebuffer", ctypes.CFUNCTYPE(None, ctypes.c_uint, ctypes.c_uint)),
        (
            b"glBlitFramebuffer",
            ctypes.CFUNCTYPE(None, *[ctypes.c_int] * 8, ctypes.c_uint, ctypes.c_uint),
        ),
    ):
        address = egl.eglGetProcAddress(name)
        if not address:
            raise RuntimeError(f"EGL has no {name.decode()}")
        functions.append(signature(address))
    return functions[0], functions[1]


def device() -> GLDevice:
    """The process's GL device, created on the first call (may raise: no EGL, no driver)."""
    global _device
    with _lock:
        if _device is None:
            _device = GLDevice()
        return _device
