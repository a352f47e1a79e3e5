"""The cameras of a real emulator process: streams with their headers, the arm seen moving
as CAN commands drive it, truth from the harness, a stream that stops."""

from __future__ import annotations

import json
import time
import urllib.request

import cv2
import numpy as np
import pytest

from backend.vision.stream import CameraStream
from protocol.bearer import bus_authorization
from protocol.messages import MotionCommand
from protocol.timing import wait_until
from rig.processes import remote_rig

pytestmark = pytest.mark.processes

STALL_TIMEOUT_S = 15.0  # a stream is called stalled 1 s after its last frame; generous for load


@pytest.fixture(scope="module")
def video_rig():
    with remote_rig(video=True) as rig:
        yield rig


def frame_after(stream: CameraStream, after: int, timeout: float = 5.0):
    frame = stream.wait_newer(after, timeout)
    assert frame is not None, f"no frame from {stream.name} ({stream.status})"
    return frame


def grey(frame) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    return cv2.GaussianBlur(image, (9, 9), 0).astype(float)  # blur away noise and snow


def test_both_streams_carry_timestamps_and_rising_sequences(video_rig):
    for name in ("left", "right"):
        stream = CameraStream(f"{video_rig.video_url}/cameras/{name}.mjpg", name)
        try:
            first = frame_after(stream, 0, 10.0)
            second = frame_after(stream, first.sequence)
            assert second.sequence > first.sequence
            assert abs(second.capture_time - time.time()) < 5.0  # wall-clock seconds
            image = cv2.imdecode(np.frombuffer(second.jpeg, np.uint8), cv2.IMREAD_COLOR)
            assert image.shape == (480, 640, 3)
        finally:
            stream.close()


def test_the_arm_is_seen_moving_as_can_commands_drive_it(video_rig):
    stream = CameraStream(f"{video_rig.video_url}/cameras/left.mjpg", "left")
    client = video_rig.open_client()
    try:
        a = frame_after(stream, 0, 10.0)
        b = frame_after(stream, a.sequence)
        still = np.abs(grey(a) - grey(b)).mean()  # noise and snow only
        assert client.enable()
        for _ in range(150):  # 1.5 s of joint 1 at 0.25 rad/s over CAN
            client.command(MotionCommand((0.25, 0, 0, 0, 0, 0)))
            client.wait_for(lambda c: False, 0.01)
        c = frame_after(stream, b.sequence)
        moved = np.abs(grey(a) - grey(c)).mean()
        assert moved > 3 * still, (moved, still)
        with urllib.request.urlopen(f"{video_rig.harness_url}/truth", timeout=5) as reply:
            truth = json.loads(reply.read())
        assert truth["joints_rad"][0] > 0.2  # the harness sees the same true arm
        assert truth["world"]["seized"] is False
    finally:
        stream.close()
        client.bus.shutdown()


def test_a_stream_that_stops_is_reported_stalled():
    with remote_rig(video=True) as rig:
        stream = CameraStream(f"{rig.video_url}/cameras/right.mjpg", "right")
        try:
            frame_after(stream, 0, 10.0)
            rig.kill_emulator()  # the camera process follows its parent
            wait_until(lambda: stream.status != "live", STALL_TIMEOUT_S, 0.05)
            assert stream.status in ("stalled", "reconnecting"), (
                f"waited for the stream of a dead emulator to stall: {stream.status!r}"
            )
        finally:
            stream.close()


def test_the_backend_reads_both_streams_without_re_encoding(video_rig):
    from backend.app import Backend
    from backend.config import BackendConfig, StreamsConfig
    from protocol.bus import open_bus

    base = f"{video_rig.video_url}/cameras"
    config = BackendConfig(
        streams=StreamsConfig(enabled=True, left=f"{base}/left.mjpg", right=f"{base}/right.mjpg")
    )
    backend = Backend(open_bus(video_rig.interface, video_rig.channel), config)
    backend.start()
    try:
        for name in ("left", "right"):
            stream, compared = backend.streams[name], 0
            frame = frame_after(stream, 0, 10.0)
            for _ in range(40):  # until a snapshot and a streamed frame are the same frame
                request = urllib.request.Request(f"{base}/{name}.jpg", headers=bus_authorization())
                with urllib.request.urlopen(request, timeout=5) as reply:
                    sequence, snapshot = int(reply.headers["X-Sequence"]), reply.read()
                frame = stream.latest()
                if sequence == frame.sequence:
                    assert snapshot == frame.jpeg  # relayed byte for byte
                    compared += 1
                    break
            assert compared == 1, "never caught the same frame on both paths"
            assert stream.status == "live"
    finally:
        backend.close()
