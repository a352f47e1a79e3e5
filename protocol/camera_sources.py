"""Where a camera's pictures come from (``[cameras.<side>] source``): the kinds of source
the backend can read, told apart by the form of the setting alone.

- ``mjpeg``: ``http://`` or ``https://``, a ``multipart/x-mixed-replace`` stream of JPEGs
  (the emulator's cameras, most IP cameras' MJPEG URL); relayed without decoding;
- ``rtsp``: ``rtsp://`` or ``rtsps://``, an RTSP camera (H.264, H.265, MJPEG, ...);
- ``sdp``: a file path ending in ``.sdp`` describing an RTP stream (``c=``, ``m=``,
  ``a=rtpmap``), e.g. what ``ffmpeg -f rtp -sdp_file`` writes;
- ``v4l2``: a Video4Linux device, ``/dev/videoN`` or a udev link under ``/dev/v4l/``.

The last three are decoded (OpenCV's VideoCapture) and encoded to JPEG for the relay.
"""

from __future__ import annotations

import re
from typing import Literal
from urllib.parse import urlsplit

SourceKind = Literal["mjpeg", "rtsp", "sdp", "v4l2"]
SOURCE_FORMS = (
    "http(s)://... (MJPEG), rtsp(s)://..., a path to an .sdp file (RTP), "
    "or a V4L2 device (/dev/videoN, /dev/v4l/...)"
)
EMULATOR_SOURCES = {
    "left": "http://127.0.0.1:8090/cameras/left.mjpg",
    "right": "http://127.0.0.1:8090/cameras/right.mjpg",
}
"""The emulator's streams on its default port (``[emulator.video]``): the cameras' default."""
_DEVICE = re.compile(r"^/dev/(video\d+|v4l/.+)$")


def source_kind(source: str) -> SourceKind:
    """The kind of ``source``; ValueError naming the accepted forms for anything else."""
    text = source.strip()
    if text != source or not text:
        raise ValueError(f"a camera source takes no surrounding blanks; got {source!r}")
    scheme = urlsplit(text).scheme.lower()
    if scheme in ("http", "https", "rtsp", "rtsps"):
        if not urlsplit(text).hostname:
            raise ValueError(f"camera source {text!r} names no host")
        return "mjpeg" if scheme.startswith("http") else "rtsp"
    if scheme in ("", "file") and text.lower().endswith(".sdp"):
        return "sdp"
    if _DEVICE.match(text):
        return "v4l2"
    raise ValueError(f"camera source {text!r} is none of: {SOURCE_FORMS}")


def shown_source(source: str) -> str:
    """``source`` as it may be shown or logged: a URL's user and password left out."""
    parts = urlsplit(source)
    if parts.password is None and parts.username is None:
        return source
    host = parts.hostname or ""
    host = f"[{host}]" if ":" in host else host
    netloc = f"{host}:{parts.port}" if parts.port else host
    return parts._replace(netloc=netloc).geturl()
