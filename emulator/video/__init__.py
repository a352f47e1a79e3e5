"""The emulated cameras: rendered in a process of their own, served as MJPEG over HTTP.

`CameraProcess` (the parent's handle) -> child process: render factory -> JPEG ->
`LatestFrame` per camera -> `MjpegServer`. See `process` for the render factory contract.
"""

from .config import VideoConfig
from .frames import Frame, LatestFrame
from .process import CameraProcess, CameraProcessError
from .server import BOUNDARY, MjpegServer

__all__ = [
    "BOUNDARY",
    "CameraProcess",
    "CameraProcessError",
    "Frame",
    "LatestFrame",
    "MjpegServer",
    "VideoConfig",
]
