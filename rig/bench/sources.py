"""The camera-source figures for `uw3hil bench`: what the backend's reader costs per frame
for each kind of source, on a 640x480 test card at 20 frames/s served on loopback by
Debian's ffmpeg (`rig.ffmpeg_cameras`). The MJPEG relay (read, split, hand on: no
decoding) is the baseline of the same run; an RTP camera (H.264 through its SDP file) is
decoded and encoded to JPEG. CPU is this process's (all its threads; ffmpeg is another
process) over the frames handed on."""

from __future__ import annotations

import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path

from backend.vision.sources import open_source

from ..ffmpeg_cameras import (
    ffmpeg_executable,
    free_rtp_port,
    free_tcp_port,
    h264_over_rtp,
    mjpeg_over_http,
    wait_for_sdp,
)

MEASURE_S = 4.0
FIRST_FRAME_TIMEOUT_S = 15.0


def _progress(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


def _measure(source: str, seconds: float) -> tuple[float, float]:
    """(frames/s handed on, CPU ms per frame) of the backend's reader of ``source``."""
    stream = open_source(source, "left")
    try:
        if stream.wait_newer(-1, FIRST_FRAME_TIMEOUT_S) is None:
            raise RuntimeError(f"no frame from {source}: {stream.status}, {stream.last_error}")
        frames, cpu, start = stream.frames_received, time.process_time(), time.monotonic()
        time.sleep(seconds)
        got = stream.frames_received - frames
        cpu_ms = (time.process_time() - cpu) * 1000
        return got / (time.monotonic() - start), cpu_ms / max(got, 1)
    finally:
        stream.close()


def source_figures(seconds: float = MEASURE_S) -> dict:
    """``source_fps_<kind>`` and ``source_cpu_ms_per_frame_<kind>`` for ``mjpeg`` (the
    relay, baseline) and ``sdp`` (decoded and encoded); {} (with a note) without ffmpeg."""
    try:
        ffmpeg_executable()
    except FileNotFoundError as exc:
        _progress(f"camera sources skipped: {exc}")
        return {}
    _progress("camera sources: MJPEG over HTTP and H.264 over RTP, from ffmpeg")
    figures = {}
    with tempfile.TemporaryDirectory(prefix="uw3hil-bench-sources-") as where:
        work = Path(where)
        port = free_tcp_port()
        sdp = work / "cam.sdp"
        kinds: dict[str, tuple[Callable[[], AbstractContextManager], str]] = {
            "mjpeg": (
                lambda: mjpeg_over_http(port, work / "mjpeg.log"),
                f"http://127.0.0.1:{port}/cam.mjpg",
            ),
            "sdp": (lambda: h264_over_rtp(free_rtp_port(), sdp, work / "rtp.log"), str(sdp)),
        }
        for kind, (serve, source) in kinds.items():
            with serve():
                if kind == "sdp":
                    wait_for_sdp(sdp)
                fps, cpu_ms = _measure(source, seconds)
            figures[f"source_fps_{kind}"] = round(fps, 1)
            figures[f"source_cpu_ms_per_frame_{kind}"] = round(cpu_ms, 2)
    return figures
