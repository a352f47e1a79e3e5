"""Helpers shared by the camera tests: distinct real JPEGs, a producer thread, polling."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import cv2
import numpy as np

from emulator.video import Frame, LatestFrame
from protocol import timing

VGA = (480, 640)


def make_jpegs(count: int, shape: tuple[int, int] = VGA, quality: int = 80) -> list[bytes]:
    """``count`` distinct JPEGs: a textured image with the index written into it."""
    rng = np.random.default_rng(7)
    base = rng.integers(0, 255, (*shape, 3), dtype=np.uint8)
    base = cv2.GaussianBlur(base, (0, 0), 3)  # camera-like texture, camera-like size
    jpegs = []
    for i in range(count):
        image = base.copy()
        cv2.putText(image, str(i), (40, 200), cv2.FONT_HERSHEY_SIMPLEX, 4, (255, 255, 255), 8)
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok
        jpegs.append(data.tobytes())
    return jpegs


class Producer:
    """Publishes the given JPEGs round-robin every ``period`` s; records every frame."""

    def __init__(self, source: LatestFrame, jpegs: list[bytes], period: float = 0.01) -> None:
        self.source, self.jpegs, self.period = source, jpegs, period
        self.published: dict[int, Frame] = {}
        self.limit: int | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self, limit: int | None = None) -> Producer:
        self.limit = limit
        self._thread.start()
        return self

    def _run(self) -> None:
        i = 0
        while not self._stop.is_set() and (self.limit is None or i < self.limit):
            frame = self.source.publish(self.jpegs[i % len(self.jpegs)], time.time())
            self.published[frame.sequence] = frame
            i += 1
            self._stop.wait(self.period)

    def join(self, timeout: float) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def wait_until(predicate: Callable[[], object], timeout: float = 3.0, step: float = 0.01) -> bool:
    """Liveness helper: poll ``predicate`` until true or ``timeout`` s have passed."""
    return bool(timing.wait_until(predicate, timeout, step))
