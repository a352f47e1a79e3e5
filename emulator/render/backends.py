"""Which renderer draws the cameras: OpenGL through EGL where it works, else NumPy/OpenCV.

``UW3HIL_RENDERER`` chooses: ``auto`` (the default: GL if a context can be made, else
the NumPy renderer), ``gl`` (GL or an error) or ``numpy``. Both renderers take the same
arguments and draw the same calibrated projection; see docs/world-and-cameras.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from protocol.cameras import CameraCalibration

from .renderer import Renderer
from .underwater import UnderwaterLook

RENDERER_ENV = "UW3HIL_RENDERER"
GL = "gl-egl"
NUMPY = "numpy"
_CHOICES = {"auto": "auto", "gl": GL, GL: GL, "numpy": NUMPY}


@dataclass(frozen=True)
class Choice:
    """The renderer that runs (`GL` or `NUMPY`) and why, in words for the log."""

    backend: str
    reason: str


def gl_unavailable() -> str | None:
    """None if this process can render with GL, else why not (makes the context)."""
    try:
        from .gl_device import device
    except ImportError as exc:
        return f"moderngl cannot be imported ({exc})"
    try:
        device()
    except Exception as exc:  # no libEGL, no driver, no context: each its own exception
        return f"no OpenGL context through EGL ({type(exc).__name__}: {exc})"
    return None


def choose(preference: str | None = None) -> Choice:
    """The renderer for ``preference`` (default: the environment's, else ``auto``)."""
    asked = (preference or os.environ.get(RENDERER_ENV) or "auto").strip().lower()
    if asked not in _CHOICES:
        raise ValueError(f"{RENDERER_ENV}={asked!r}: expected one of auto, gl, numpy")
    wanted = _CHOICES[asked]
    if wanted == NUMPY:
        return Choice(NUMPY, "asked for")
    why_not = gl_unavailable()
    if why_not is None:
        from .gl_device import device

        how = "asked for" if wanted == GL else "available"
        return Choice(GL, f"{how}: {device().name}")
    if wanted == GL:
        raise RuntimeError(f"the GL renderer was asked for ({asked!r}): {why_not}")
    return Choice(NUMPY, f"fallback: {why_not}")


def renderer_class(backend: str) -> type:
    """The class of ``backend`` (`GL` or `NUMPY`)."""
    if backend == GL:
        from .gl import GLRenderer

        return GLRenderer
    if backend == NUMPY:
        return Renderer
    raise ValueError(f"unknown renderer {backend!r}: expected {GL!r} or {NUMPY!r}")


def make_renderer(
    backend: str,
    calibration: CameraCalibration,
    look: UnderwaterLook | None = None,
    seed: int = 0,
    **options: Any,
) -> Any:
    """A renderer of ``backend`` for one camera (`Renderer`'s arguments)."""
    return renderer_class(backend)(calibration, look, seed, **options)
