"""What every camera source's reader shares: a daemon thread that connects, reads and
reconnects with backoff, the newest frame kept (never a queue), listeners, and the status
an operator reads. `CameraStream` (MJPEG over HTTP, relayed untouched) and
`CaptureStream` (RTSP, RTP, V4L2, decoded and encoded to JPEG) fill in `_read_stream`.

Status, as an operator would read it:

- ``connecting``: no frame yet (first attempt); ``reconnecting``: the connection failed
  or ended and is being retried, the last frame (if any) still recent;
- ``live``: frames arrive, the newest is at most ``stall_timeout_s`` old;
- ``stalled``: there was a picture, and none came for ``stall_timeout_s``; the reader
  closes the connection and reconnects with backoff until frames come again;
- ``closed``: after `SourceStream.close`.

The status is worked out from the clock when it is read, not by the reader thread, so a
source that stops is reported stalled ``stall_timeout_s`` after its last frame even while
the reader is still blocked waiting for it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import ClassVar, Literal

from .multipart import StreamError

log = logging.getLogger("uw3hil.backend.camera")

TimeSource = Literal["camera", "receipt"]
Listener = Callable[["StreamFrame"], None]


@dataclass(frozen=True)
class StreamFrame:
    """One frame as received: for an MJPEG source ``jpeg`` is byte for byte what the camera
    sent; for a decoded source, the decoded picture encoded once.

    ``capture_time`` (when the camera took it, as the source says: the ``X-Timestamp`` of
    an MJPEG part, a V4L2 buffer's timestamp; else when it was received, and then
    ``time_source`` is ``"receipt"``), ``received_time`` (`time.time()` on receipt) and
    ``served_time`` (the camera server's ``X-Served-Timestamp``, when it began writing the
    frame; None when it does not say) are wall-clock seconds since the epoch; their
    differences are latencies when camera and backend share a clock. ``sequence``
    restarts if the camera restarts.
    """

    camera: str
    jpeg: bytes
    sequence: int
    capture_time: float
    received_time: float
    served_time: float | None = None
    time_source: TimeSource = "camera"


class Stalled(Exception):
    """No frame within the stall timeout: the reader drops the connection and retries."""


class SourceStream:
    """Reads one camera's source on a daemon thread, started by `_start` (the subclass's
    constructor calls it last).

    ``listeners`` are called with each new `StreamFrame` on a reader thread: keep them
    short (hand the frame to a queue or an event loop). A listener that raises is logged
    and does not stop the reader. ``clock`` (monotonic seconds) times stalls.
    """

    kind: str = "?"
    """The source's kind (`protocol.camera_sources.SourceKind`)."""
    errors: ClassVar[tuple[type[Exception], ...]] = (OSError, StreamError, ValueError)
    """What a failed connection or read raises: reported, then retried."""

    def __init__(
        self,
        source: str,
        name: str,
        stall_timeout_s: float = 1.0,
        reconnect_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        *,
        max_backoff_s: float = 5.0,
        listeners: Iterable[Listener] = (),
    ) -> None:
        if stall_timeout_s <= 0 or reconnect_s <= 0 or max_backoff_s < reconnect_s:
            raise ValueError("stall_timeout_s, reconnect_s > 0 and max_backoff_s >= reconnect_s")
        self.source, self.name, self.clock = source, name, clock
        self.stall_timeout_s, self.reconnect_s = stall_timeout_s, reconnect_s
        self.max_backoff_s = max_backoff_s
        self.listeners: list[Listener] = list(listeners)
        self.frames_received = 0
        self.frames_skipped = 0  # complete frames passed over for a newer one
        self.reconnects = 0  # connection attempts after the first
        self.listener_errors = 0
        self.last_error: str | None = None
        self._condition = threading.Condition()
        self._latest: StreamFrame | None = None
        self._latest_at: float | None = None  # clock() of the newest frame
        self._phase = "connecting"
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera:{name}", daemon=True)

    def _start(self) -> None:
        self._thread.start()

    # what readers use
    def latest(self) -> StreamFrame | None:
        return self._latest

    def wait_newer(self, after_seq: int, timeout: float | None) -> StreamFrame | None:
        """The newest frame once its sequence differs from ``after_seq``; None on timeout.

        "Differs", not "exceeds": only the newest frame is kept, so a different sequence
        is a newer frame, and this stays right when a restarted camera counts from 1.
        """
        with self._condition:
            self._condition.wait_for(
                lambda: self._closed.is_set() or self._other(after_seq), timeout
            )
            return self._latest if self._other(after_seq) else None

    def _other(self, sequence: int) -> bool:
        return self._latest is not None and self._latest.sequence != sequence

    @property
    def status(self) -> str:
        with self._condition:
            phase, last = self._phase, self._latest_at
        if phase == "closed":
            return "closed"
        fresh = last is not None and self.clock() - last <= self.stall_timeout_s
        if phase == "streaming" and fresh:
            return "live"
        if last is not None and not fresh:
            return "stalled"
        return "connecting" if phase in ("connecting", "streaming") else "reconnecting"

    @property
    def time_source(self) -> TimeSource | None:
        """Where the newest frame's capture time came from; None before the first frame."""
        frame = self._latest
        return None if frame is None else frame.time_source

    def close(self, timeout: float = 2.0) -> None:
        """Stop reading and release the connection; `wait_newer` callers wake up."""
        self._closed.set()
        self._abort_connection()
        with self._condition:
            self._phase = "closed"
            self._condition.notify_all()
        if self._thread is not threading.current_thread() and self._thread.is_alive():
            self._thread.join(timeout)

    def __enter__(self) -> SourceStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # for subclasses
    def _read_stream(self) -> None:
        """Connect and read until the source ends (return) or fails (raise `Stalled` or
        one of `errors`); call `_set_phase("streaming")` once connected and `_deliver`
        for each frame."""
        raise NotImplementedError

    def _abort_connection(self) -> None:
        """Release the connection; may be called from another thread to wake a read."""

    # the reader thread
    def _run(self) -> None:
        delay = self.reconnect_s
        while not self._closed.is_set():
            frames_before = self.frames_received
            try:
                self._read_stream()
                error = "the camera ended the stream"
            except Stalled:
                error = f"no frame for {self.stall_timeout_s:g} s"
            except self.errors as exc:
                error = f"{type(exc).__name__}: {exc}"
            finally:
                self._abort_connection()
            if self._closed.is_set():
                break
            if self.frames_received > frames_before:
                delay = self.reconnect_s  # it worked for a while: retry promptly
                log.warning("camera %s: %s; reconnecting", self.name, error)
            elif self.last_error != error:
                log.info("camera %s: %s; retrying", self.name, error)
            self.last_error = error
            self._set_phase("reconnecting")
            self._closed.wait(delay)
            delay = min(2 * delay, self.max_backoff_s)
            self.reconnects += 1

    def _deliver(self, frame: StreamFrame) -> None:
        if self.frames_received and self.status != "live":
            log.info("camera %s: live again", self.name)
        with self._condition:
            self._latest, self._latest_at = frame, self.clock()
            self.frames_received += 1
            self._condition.notify_all()
        for listener in list(self.listeners):
            try:
                listener(frame)
            except Exception:
                self.listener_errors += 1
                if self.listener_errors == 1 or self.listener_errors % 1000 == 0:
                    log.exception("camera %s: listener %r failed", self.name, listener)

    def _set_phase(self, phase: str) -> None:
        with self._condition:
            if self._phase != "closed":  # close() has the last word
                self._phase = phase
