"""Every kind of camera source, served on loopback by Debian's ffmpeg (a 640x480 test card
at 20 frames/s), read as the backend reads it: the frames keep arriving (their rate is a
figure of `uw3hil bench --only sources`, not a test's), decode to the source's size, say where their capture
time came from; a source that goes away is reported and read again once it is back."""

from __future__ import annotations

import glob
import os
import threading
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.vision.capture import CaptureStream
from backend.vision.reader import SourceStream, StreamFrame
from backend.vision.sources import open_source
from backend.vision.stream import CameraStream
from protocol.timing import wait_until

from .ffmpeg_sources import (
    FPS,
    SIZE,
    FFmpeg,
    RtspRelay,
    ffmpeg_or_skip,
    free_rtp_port,
    free_tcp_port,
    h264_over_rtp,
    mjpeg_over_http,
    wait_for_sdp,
)

FIRST_FRAME_TIMEOUT_S = 15.0  # ffmpeg's start, and for H.264 the first key frame; load
NEW_FRAMES = FPS  # a second of the source's frames after the first (their rate is a
NEW_FRAMES_S = 30.0  # figure of `uw3hil bench --only sources`), however slow the machine
STATUS_TIMEOUT_S = 15.0


@pytest.fixture(autouse=True)
def _ffmpeg() -> None:
    ffmpeg_or_skip()


def first_frame(stream: SourceStream) -> StreamFrame:
    frame = stream.wait_newer(-1, FIRST_FRAME_TIMEOUT_S)
    assert frame is not None, f"no frame from {stream.source}: {stream.status}, {stream.last_error}"
    return frame


def assert_frames_keep_coming(stream: SourceStream) -> None:
    """`NEW_FRAMES` more frames handed on (skipped ones left out)."""
    before = stream.frames_received
    more = wait_until(lambda: stream.frames_received >= before + NEW_FRAMES, NEW_FRAMES_S, 0.02)
    assert more, (
        f"{stream.frames_received - before} new frames from {stream.source}: {stream.status}"
    )


def decoded(frame: StreamFrame) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None, "the frame is not a JPEG"
    return image


@pytest.fixture
def rtp(tmp_path: Path) -> Iterator[tuple[Path, object]]:
    """An H.264 RTP stream on loopback and its SDP file; the ffmpeg behind it."""
    sdp = tmp_path / "cam.sdp"
    sender = h264_over_rtp(free_rtp_port(), sdp, tmp_path / "ffmpeg.log")
    with sender:
        wait_for_sdp(sdp)
        yield sdp, sender


def test_an_http_mjpeg_camera_is_relayed_untouched(tmp_path: Path) -> None:
    port = free_tcp_port()
    with mjpeg_over_http(port, tmp_path / "ffmpeg.log"):
        stream = open_source(f"http://127.0.0.1:{port}/cam.mjpg", "left")
        try:
            assert isinstance(stream, CameraStream)
            frame = first_frame(stream)
            assert_frames_keep_coming(stream)
            assert decoded(frame).shape == (SIZE[1], SIZE[0], 3)
            assert b"Lavc" in frame.jpeg[:200]  # ffmpeg's own JPEG: relayed, not re-encoded
            assert frame.time_source == "receipt"  # no X-Timestamp: stamped on arrival
            assert frame.capture_time == frame.received_time
            assert stream.status == "live" and stream.kind == "mjpeg"
        finally:
            stream.close()


def test_h264_over_rtp_through_its_sdp_file(rtp) -> None:
    sdp, _ = rtp
    stream = open_source(str(sdp), "right", jpeg_quality=80)
    try:
        assert isinstance(stream, CaptureStream) and stream.kind == "sdp"
        first = first_frame(stream)
        assert_frames_keep_coming(stream)
        newest = stream.latest()
        assert newest is not None and newest.sequence > first.sequence
        assert decoded(newest).shape == (SIZE[1], SIZE[0], 3)
        assert newest.time_source == "receipt" and newest.camera == "right"
        assert stream.status == "live"
    finally:
        stream.close()


def test_h264_over_rtsp(tmp_path: Path) -> None:
    relay = RtspRelay()
    sender = h264_over_rtp(relay.udp_port, tmp_path / "cam.sdp", tmp_path / "ffmpeg.log")
    try:
        with sender:
            relay.describe(wait_for_sdp(tmp_path / "cam.sdp"))
            stream = open_source(relay.url, "left")
            try:
                assert isinstance(stream, CaptureStream) and stream.kind == "rtsp"
                first_frame(stream)
                assert_frames_keep_coming(stream)
                assert decoded(stream.latest()).shape == (SIZE[1], SIZE[0], 3)
                relay.drop_players()  # the camera hangs up: reported, then read again
                wait_until(lambda: stream.reconnects >= 1, STATUS_TIMEOUT_S, 0.02)
                assert stream.reconnects >= 1, stream.status
                again = stream.frames_received
                wait_until(lambda: stream.frames_received > again, FIRST_FRAME_TIMEOUT_S, 0.05)
                assert stream.frames_received > again, stream.last_error
            finally:
                stream.close()
    finally:
        relay.close()


def loopback_devices() -> list[str]:
    """V4L2 devices made by v4l2loopback (its sysfs name says so)."""
    found = []
    for name in glob.glob("/sys/class/video4linux/video*/name"):
        text = Path(name).read_text().lower()
        if "loopback" in text or "dummy" in text:
            found.append("/dev/" + Path(name).parent.name)
    return found


def test_a_v4l2_loopback_device(tmp_path: Path) -> None:
    devices = loopback_devices()
    if not devices:
        modules = "" if os.path.exists("/proc/modules") else " (this kernel loads no modules)"
        pytest.skip(f"no v4l2loopback device: `modprobe v4l2loopback` first{modules}")
    device = devices[0]
    with FFmpeg(["-pix_fmt", "yuyv422", "-f", "v4l2", device], tmp_path / "ffmpeg.log"):
        stream = open_source(device, "left")
        try:
            first_frame(stream)
            assert_frames_keep_coming(stream)
            assert decoded(stream.latest()).shape == (SIZE[1], SIZE[0], 3)
        finally:
            stream.close()


def test_an_rtp_source_that_goes_away_is_reported_and_read_again(rtp) -> None:
    sdp, sender = rtp
    stream = open_source(str(sdp), "left", reconnect_s=0.2, max_backoff_s=1.0)
    try:
        first_frame(stream)
        sender.stop()  # the camera goes away
        wait_until(lambda: stream.status != "live", STATUS_TIMEOUT_S, 0.02)
        assert stream.status in ("stalled", "reconnecting"), stream.status
        wait_until(lambda: stream.reconnects >= 1, STATUS_TIMEOUT_S, 0.05)
        assert stream.reconnects >= 1 and stream.last_error, "not retried"
        before = stream.frames_received
        sender.start()  # it comes back on the same port
        wait_until(lambda: stream.status == "live", 3 * FIRST_FRAME_TIMEOUT_S, 0.05)
        assert stream.status == "live" and stream.frames_received > before, stream.last_error
    finally:
        stream.close()


class _Blocked(SourceStream):
    """A source that gives one frame and then blocks in its read, as a capture waiting
    for a camera that has gone quiet."""

    kind = "sdp"

    def __init__(self, clock) -> None:
        super().__init__("/x.sdp", "left", 1.0, clock=clock)
        self.release = threading.Event()
        self._start()

    def _read_stream(self) -> None:
        self._set_phase("streaming")
        self._deliver(StreamFrame("left", b"jpeg", 1, 0.0, 0.0, None, "receipt"))
        self.release.wait()


def test_the_status_turns_stalled_at_the_stall_timeout_while_the_read_still_waits() -> None:
    now = [100.0]
    stream = _Blocked(lambda: now[0])
    try:
        assert stream.wait_newer(-1, 5.0) is not None
        now[0] += 0.99
        assert stream.status == "live"
        now[0] += 0.02  # 1.01 s after the frame, the reader still blocked in its read
        assert stream.status == "stalled"
    finally:
        stream.release.set()
        stream.close()


def test_a_missing_device_is_retried_and_says_why() -> None:
    device = next(f"/dev/video{n}" for n in range(90, 100) if not os.path.exists(f"/dev/video{n}"))
    stream = open_source(device, "right", reconnect_s=0.05, max_backoff_s=0.1)
    try:
        assert isinstance(stream, CaptureStream) and stream.kind == "v4l2"
        wait_until(lambda: stream.reconnects >= 2, STATUS_TIMEOUT_S, 0.02)
        assert stream.status == "reconnecting" and stream.latest() is None
        assert f"cannot open {device}" in (stream.last_error or ""), stream.last_error
    finally:
        stream.close()
