"""The loopback cameras of `rig.ffmpeg_cameras`, and a skip where ffmpeg is missing."""

from __future__ import annotations

import shutil

import pytest

from rig.ffmpeg_cameras import (
    FPS,
    NO_FFMPEG,
    SIZE,
    FFmpeg,
    RtspRelay,
    free_rtp_port,
    free_tcp_port,
    h264_over_rtp,
    mjpeg_over_http,
    wait_for_sdp,
)

__all__ = [
    "FPS",
    "SIZE",
    "FFmpeg",
    "RtspRelay",
    "ffmpeg_or_skip",
    "free_rtp_port",
    "free_tcp_port",
    "h264_over_rtp",
    "mjpeg_over_http",
    "wait_for_sdp",
]


def ffmpeg_or_skip() -> str:
    found = shutil.which("ffmpeg")
    if found is None:
        pytest.skip(NO_FFMPEG)
    return found
