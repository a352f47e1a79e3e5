"""CameraProcess: a real spawned child, rendering a test factory, read over HTTP."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from emulator.video import CameraProcess, CameraProcessError

from .factories import grey_level
from .helpers import wait_until
from .mjpeg_client import PartReader

pytestmark = pytest.mark.processes

FACTORY = "tests.emulator.video.factories:counter_factory"
REPO = Path(__file__).resolve().parents[3]
GREY_TOLERANCE = 6  # JPEG at quality 80 keeps a flat grey within a few levels


def grey_of(jpeg: bytes) -> float:
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    return float(np.median(image[:, image.shape[1] // 4 :]))  # right of the camera stripe


def process_state(pid: int) -> str | None:
    """The process's state letter from /proc (Z = zombie), None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return None


@pytest.fixture
def cameras():
    process = CameraProcess().start(FACTORY, {"width": 160, "height": 120}, fps=50, jpeg_quality=80)
    yield process
    process.stop()


def test_frames_arrive_and_follow_the_published_state(cameras) -> None:
    assert cameras.cameras == ["left", "right"] and cameras.alive
    cameras.publish({"counter": 1})
    reader = PartReader(cameras.port, "/cameras/right.mjpg")
    try:
        sequences, greys = [], []
        for _ in range(5):
            headers, body = reader.next_part()
            sequences.append(int(headers["x-sequence"]))
            greys.append(grey_of(body))
        assert sequences == sorted(set(sequences))
        assert all(abs(g - grey_level(1)) <= GREY_TOLERANCE for g in greys), greys

        cameras.publish({"counter": 4})
        for _ in range(200):  # the frames rendered from the old state drain within a few
            headers, body = reader.next_part()
            assert int(headers["x-sequence"]) > sequences[-1]
            sequences.append(int(headers["x-sequence"]))
            if abs(grey_of(body) - grey_level(4)) <= GREY_TOLERANCE:
                break
        else:
            pytest.fail("the new state never showed in the rendered frames")
    finally:
        reader.close()


def test_publish_never_blocks_even_on_a_frozen_child(cameras) -> None:
    os.kill(cameras.pid, signal.SIGSTOP)  # the child reads nothing while stopped
    try:
        accepted = [cameras.publish({"counter": i, "pad": "x" * 200}) for i in range(10_000)]
    finally:
        os.kill(cameras.pid, signal.SIGCONT)
    assert all(accepted) and cameras.dropped == 0
    # The child then renders the newest state, not a backlog.
    assert wait_until(lambda: cameras.frames_rendered > 0)
    reader = PartReader(cameras.port, "/cameras/left.mjpg")
    try:
        for _ in range(50):
            if abs(grey_of(reader.next_part()[1]) - grey_level(9_999)) <= GREY_TOLERANCE:
                break
        else:
            pytest.fail("the newest state did not reach the renderer")
    finally:
        reader.close()


def test_stop_ends_the_child(cameras) -> None:
    pid = cameras.pid
    assert cameras.stop() == 0
    assert not cameras.alive and process_state(pid) is None


def test_sigterm_makes_the_child_exit_cleanly(cameras) -> None:
    os.kill(cameras.pid, signal.SIGTERM)
    assert wait_until(lambda: not cameras.alive)
    assert cameras.stop() == 0


def test_a_killed_child_is_reaped_and_no_zombie_is_left(cameras) -> None:
    pid = cameras.pid
    os.kill(pid, signal.SIGKILL)
    assert wait_until(lambda: not cameras.alive)
    assert process_state(pid) is None  # `alive` reaped it
    assert cameras.stop() == -signal.SIGKILL


def test_the_child_exits_when_its_parent_dies() -> None:
    script = textwrap.dedent(
        f"""
        import time
        from emulator.video import CameraProcess
        if __name__ == "__main__":
            cameras = CameraProcess().start({FACTORY!r}, {{}}, fps=20, jpeg_quality=80)
            print(cameras.pid, flush=True)
            time.sleep(60)  # alive until the test kills it
        """
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        child = int(parent.stdout.readline())
        assert process_state(child) not in (None, "Z")
        parent.kill()
        parent.wait(5)
        # Orphaned, it notices within a frame period; init reaps it (or it lingers as Z).
        assert wait_until(lambda: process_state(child) in (None, "Z"), timeout=5.0)
    finally:
        parent.kill()
        parent.stdout.close()


def test_a_bad_factory_path_fails_start_with_its_name() -> None:
    with pytest.raises(CameraProcessError, match="no_such_module"):
        CameraProcess().start("no_such_module:factory", {}, fps=10, jpeg_quality=80)
    with pytest.raises(CameraProcessError, match="always fails"):
        CameraProcess().start(
            "tests.emulator.video.factories:failing_factory", {}, fps=10, jpeg_quality=80
        )


def test_a_failing_renderer_keeps_the_process_serving() -> None:
    process = CameraProcess().start(
        "tests.emulator.video.factories:broken_render_factory", {}, fps=50, jpeg_quality=80
    )
    try:
        process.publish({"counter": 1})
        assert wait_until(lambda: process.frames_rendered >= 3)
        assert process.alive
        snapshot = PartReader(process.port, "/cameras/only.jpg")
        assert snapshot.status == 503  # no frame could be made, and it says so
        snapshot.close()
    finally:
        process.stop()


def test_publish_refuses_a_state_larger_than_the_buffer() -> None:
    with pytest.raises(ValueError, match="max_state_bytes=1024"):
        CameraProcess(max_state_bytes=1024).publish({"blob": b"x" * 2000})
