"""The newest encoded frame of one camera, shared between a producer and many readers.

A camera is a fire hose, not a queue: a reader that falls behind must get the newest
frame next, never a backlog of old ones, and it must never hold up the producer. So the
holder keeps exactly one frame; `publish` replaces it and wakes the readers; a reader
asks for "anything newer than what I have" and skips whatever it missed.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass


@dataclass(frozen=True)
class Frame:
    """One encoded camera frame.

    ``sequence`` counts frames of this camera from 1 (0 means "none yet" to readers);
    ``capture_time`` is the wall-clock time of capture, seconds since the epoch
    (`time.time()`), so that another process on the same host can compute latency.
    """

    jpeg: bytes
    sequence: int
    capture_time: float


class LatestFrame:
    """A thread-safe holder of the newest frame: one writer, any number of readers."""

    def __init__(self) -> None:
        self._condition = threading.Condition()
        self._frame: Frame | None = None
        self._closed = False

    def publish(self, jpeg: bytes, capture_time: float | None = None) -> Frame:
        """Replace the frame; ``capture_time`` defaults to now. Never waits for readers."""
        if not isinstance(jpeg, bytes | bytearray | memoryview):
            raise TypeError(f"jpeg must be bytes, got {type(jpeg).__name__}")
        stamp = time.time() if capture_time is None else float(capture_time)
        with self._condition:
            sequence = 1 if self._frame is None else self._frame.sequence + 1
            self._frame = Frame(bytes(jpeg), sequence, stamp)
            self._condition.notify_all()
            return self._frame

    def latest(self) -> Frame | None:
        """The newest frame, or None before the first `publish`."""
        with self._condition:
            return self._frame

    @property
    def sequence(self) -> int:
        """The newest frame's sequence number; 0 before the first frame."""
        frame = self._frame  # one attribute read: atomic, no lock needed
        return 0 if frame is None else frame.sequence

    def wait_newer(self, after_seq: int, timeout: float | None) -> Frame | None:
        """The newest frame if its sequence exceeds ``after_seq``, waiting up to ``timeout`` s.

        Returns None on timeout or once the holder is closed. Frames published while the
        caller was away are skipped on purpose: only the newest one is ever handed out.
        """
        with self._condition:
            self._condition.wait_for(lambda: self._closed or self._newer(after_seq), timeout)
            return self._frame if not self._closed and self._newer(after_seq) else None

    def _newer(self, after_seq: int) -> bool:
        return self._frame is not None and self._frame.sequence > after_seq

    def close(self) -> None:
        """Wake every waiting reader for good (shutdown); later waits return None at once."""
        with self._condition:
            self._closed = True
            self._condition.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed
