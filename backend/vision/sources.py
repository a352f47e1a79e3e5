"""A camera's reader chosen by the form of its source (`protocol.camera_sources`): an
MJPEG stream relayed untouched (`CameraStream`), anything else decoded and encoded to
JPEG (`CaptureStream`). Both are `SourceStream`s: one status, one newest frame."""

from __future__ import annotations

from typing import Any

from protocol.camera_sources import source_kind

from .capture import CaptureStream
from .reader import SourceStream
from .stream import CameraStream

__all__ = ["SourceStream", "open_source"]


def open_source(
    source: str,
    name: str,
    stall_timeout_s: float = 1.0,
    *,
    jpeg_quality: int = 85,
    **options: Any,
) -> SourceStream:
    """The reader of ``source`` for camera ``name``, reading from now on; ``options`` go
    to its constructor (``reconnect_s``, ``max_backoff_s``, ``listeners``, ...)."""
    if source_kind(source) == "mjpeg":
        return CameraStream(source, name, stall_timeout_s, **options)
    return CaptureStream(source, name, stall_timeout_s, jpeg_quality=jpeg_quality, **options)
