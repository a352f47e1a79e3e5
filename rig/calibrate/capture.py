"""Frames from both camera streams, as the backend reads them, and the harness's board.

`StereoGrabber` reads the two cameras as the backend does (`backend.vision.sources`: the
emulator's MJPEG streams, the ROV's IP cameras, RTSP, RTP, V4L2) and hands out a pair of
decoded frames both captured after a given instant. `BoardHarness` places the emulator's
board (its test harness, `POST /place`): only for the emulator, never on a real rig.
"""

from __future__ import annotations

import time

import cv2
import httpx
import numpy as np

from backend.vision.sources import open_source
from protocol.bearer import bus_authorization

FRAME_TIMEOUT_S = 10.0
SETTLE_S = 0.2  # a frame captured this soon after a change may show the state before it


class CaptureError(RuntimeError):
    """A camera gave no frame in time, or the harness refused."""


class StereoGrabber:
    """Both cameras' newest frames, decoded (BGR), captured after an instant."""

    def __init__(self, left: str, right: str) -> None:
        self.streams = (open_source(left, "left"), open_source(right, "right"))

    def close(self) -> None:
        for stream in self.streams:
            stream.close()

    def __enter__(self) -> StereoGrabber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def grab(self, after: float, timeout_s: float = FRAME_TIMEOUT_S) -> tuple[np.ndarray, ...]:
        """(left, right) BGR images, each captured (the camera's timestamp, wall-clock s)
        `SETTLE_S` after ``after``: a camera renders (or exposes) from a state sampled up
        to a frame period before its timestamp."""
        after += SETTLE_S
        deadline = time.monotonic() + timeout_s
        images = []
        for stream in self.streams:
            sequence = -1
            while True:
                left = deadline - time.monotonic()
                frame = stream.wait_newer(sequence, max(0.0, left))
                if frame is None:
                    raise CaptureError(
                        f"camera {stream.name}: no frame captured after the board settled "
                        f"within {timeout_s:g} s ({stream.status}; {stream.url})"
                    )
                sequence = frame.sequence
                if frame.capture_time >= after:
                    break
            image = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise CaptureError(f"camera {stream.name}: a frame is not a JPEG image")
            images.append(image)
        return tuple(images)


class BoardHarness:
    """The emulator's test harness, for the board only."""

    def __init__(self, url: str) -> None:
        self.http = httpx.Client(base_url=url.rstrip("/"), headers=bus_authorization(), timeout=10)

    def close(self) -> None:
        self.http.close()

    def place(self, pose: np.ndarray | None, frame: str = "base") -> float:
        """Put the board at ``pose`` (4x4 in ``frame``; None: away); the wall-clock instant
        after which frames show it there."""
        body = {"object": "board", "pose": None if pose is None else np.asarray(pose).tolist()}
        response = self.http.post("/place", json={**body, "frame": frame})
        if response.status_code >= 400:
            raise CaptureError(f"harness POST /place: {response.status_code} {response.text}")
        return time.time()
