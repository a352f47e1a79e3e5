"""A camera's MJPEG stream, read in the background; the newest frame is kept, untouched.

The same client reads the emulator's cameras and, in a real deployment, the ROV's IP
cameras: plain HTTP, ``multipart/x-mixed-replace`` split on the boundary its
``Content-Type`` names. ``X-Sequence`` and ``X-Timestamp`` part headers are used when the
camera sends them (the emulator does); otherwise frames are counted and stamped on
receipt. The JPEG bytes are never decoded or re-encoded here: the backend relays them.

No backlog on the way in: the socket's receive buffer is kept to a few frames
(``receive_buffer_bytes``, set before connecting so that it bounds the TCP window), and
whatever has arrived is read before anything is handed on, so that of the parts it
completes only the newest reaches the listeners (the others count in `frames_skipped`).

Status, as an operator would read it:

- ``connecting``: no frame yet (first attempt); ``reconnecting``: the connection failed
  or ended and is being retried, the last frame (if any) still recent;
- ``live``: frames arrive, the newest is at most ``stall_timeout_s`` old;
- ``stalled``: there was a picture, and none came for ``stall_timeout_s``; the reader
  closes the connection and reconnects with backoff until frames come again;
- ``closed``: after `CameraStream.close`.
"""

from __future__ import annotations

import contextlib
import http.client
import logging
import select
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from urllib.parse import urlsplit

from protocol.bearer import bus_authorization

from .multipart import MultipartParser, StreamError, boundary_of

__all__ = ["CameraStream", "MultipartParser", "StreamError", "StreamFrame", "boundary_of"]

log = logging.getLogger("uw3hil.backend.camera")

Listener = Callable[["StreamFrame"], None]
_READ_SIZE = 64 * 1024
# Reads of what has already arrived before the newest complete part is handed on: enough
# to empty a receive buffer of a few frames, bounded so that a camera faster than this
# reader still gets its frames delivered.
_CATCH_UP_READS = 8
RECEIVE_BUFFER_BYTES = 64 * 1024  # Linux doubles it: two or three VGA frames


@dataclass(frozen=True)
class StreamFrame:
    """One frame as received: ``jpeg`` is byte for byte what the camera sent.

    ``capture_time`` (the camera's ``X-Timestamp``), ``received_time`` (`time.time()`
    on receipt) and ``served_time`` (the camera server's ``X-Served-Timestamp``, when it
    began writing the frame; None when it does not say) are wall-clock seconds since the
    epoch; their differences are latencies when camera and backend share a clock.
    ``sequence`` restarts if the camera restarts.
    """

    camera: str
    jpeg: bytes
    sequence: int
    capture_time: float
    received_time: float
    served_time: float | None = None


class _Stalled(Exception):
    pass


def _number(headers: dict[str, str], key: str, kind: type, default: float | None) -> float | None:
    """A numeric header, or ``default`` when it is absent or garbled (plain IP cameras)."""
    try:
        return kind(headers[key])
    except (KeyError, ValueError):
        return default


def _connect(receive_buffer_bytes: int | None) -> Callable[..., socket.socket]:
    """`socket.create_connection` that bounds the receive buffer before connecting (after
    it, the TCP window has already been offered)."""

    def create(
        address: tuple[str, int], timeout: float | None = None, source: object = None
    ) -> socket.socket:
        host, port = address
        error: OSError | None = None
        for family, kind, proto, _, where in socket.getaddrinfo(host, port, 0, socket.SOCK_STREAM):
            sock = socket.socket(family, kind, proto)
            try:
                if receive_buffer_bytes:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
                sock.settimeout(timeout)
                sock.connect(where)
                return sock
            except OSError as exc:
                sock.close()
                error = exc
        raise error or OSError(f"cannot resolve {host}")

    return create


class _BoundedReceive:
    """An http.client connection whose socket gets its receive buffer bounded before it
    connects (through `_create_connection`, the hook http.client's `connect` calls)."""

    receive_buffer_bytes: int | None = None

    def _create_connection(
        self, address: tuple[str, int], timeout: float | None = None, source: object = None
    ) -> socket.socket:
        return _connect(self.receive_buffer_bytes)(address, timeout, source)


class _BoundedHTTPConnection(_BoundedReceive, http.client.HTTPConnection):
    pass


class _BoundedHTTPSConnection(_BoundedReceive, http.client.HTTPSConnection):
    pass


def _readable(sock: socket.socket | None) -> bool:
    """Data waits in the socket now (no waiting)."""
    if sock is None:
        return False
    with contextlib.suppress(OSError, ValueError):
        return bool(select.select([sock], [], [], 0.0)[0])
    return False


class CameraStream:
    """Reads one camera's MJPEG stream on a daemon thread, started at construction.

    ``listeners`` are called with each new `StreamFrame` on the reader thread: keep them
    short (hand the frame to a queue or an event loop). A listener that raises is logged
    and does not stop the reader. ``clock`` (monotonic seconds) times stalls.
    """

    def __init__(
        self,
        url: str,
        name: str,
        stall_timeout_s: float = 1.0,
        reconnect_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        *,
        max_backoff_s: float = 5.0,
        listeners: Iterable[Listener] = (),
        receive_buffer_bytes: int | None = RECEIVE_BUFFER_BYTES,
    ) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"camera {name}: {url!r} is not an http:// or https:// URL")
        if stall_timeout_s <= 0 or reconnect_s <= 0 or max_backoff_s < reconnect_s:
            raise ValueError("stall_timeout_s, reconnect_s > 0 and max_backoff_s >= reconnect_s")
        self.url, self.name, self.clock = url, name, clock
        self.stall_timeout_s, self.reconnect_s = stall_timeout_s, reconnect_s
        self.max_backoff_s = max_backoff_s
        self.listeners: list[Listener] = list(listeners)
        self.receive_buffer_bytes = receive_buffer_bytes
        self.frames_received = 0
        self.frames_skipped = 0  # complete frames passed over for a newer one
        self.reconnects = 0  # connection attempts after the first
        self.listener_errors = 0
        self.last_error: str | None = None
        self._condition = threading.Condition()
        self._latest: StreamFrame | None = None
        self._latest_at: float | None = None  # clock() of the newest frame
        self._phase = "connecting"
        self._socket: socket.socket | None = None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera:{name}", daemon=True)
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

    def close(self, timeout: float = 2.0) -> None:
        """Stop reading and release the connection; `wait_newer` callers wake up."""
        self._closed.set()
        self._abort_connection()
        with self._condition:
            self._phase = "closed"
            self._condition.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def __enter__(self) -> CameraStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # the reader thread
    def _run(self) -> None:
        delay = self.reconnect_s
        while not self._closed.is_set():
            frames_before = self.frames_received
            try:
                self._read_stream()
                error = "the camera ended the stream"
            except _Stalled:
                error = f"no frame for {self.stall_timeout_s:g} s"
            except (OSError, http.client.HTTPException, StreamError, ValueError) as exc:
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

    def _read_stream(self) -> None:
        parts = urlsplit(self.url)
        https = parts.scheme == "https"
        kind = _BoundedHTTPSConnection if https else _BoundedHTTPConnection
        # The socket timeout is the stall timeout: a read that waits longer is a stall.
        connection = kind(parts.hostname, parts.port, timeout=self.stall_timeout_s)
        connection.receive_buffer_bytes = self.receive_buffer_bytes
        connection.connect()
        with self._condition:
            # Kept apart: http.client drops connection.sock once the response owns it.
            self._socket = connection.sock
            if self._closed.is_set():
                return
        path = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
        # The emulator's streams admit the rig's own clients: the bus token.
        headers = {"Accept": "multipart/x-mixed-replace", **bus_authorization()}
        connection.request("GET", path, headers=headers)
        response = connection.getresponse()
        if response.status != 200:
            text = response.read(200).decode("latin-1", "replace").strip()
            raise StreamError(f"HTTP {response.status} {response.reason}: {text}")
        parser = MultipartParser(boundary_of(response.getheader("Content-Type")))
        self._set_phase("streaming")
        connected_at = self.clock()
        while not self._closed.is_set():
            complete, ended = self._read_available(response, parser)
            if complete:
                self.frames_skipped += len(complete) - 1
                self._deliver(*complete[-1])
            if ended:
                return
            # Bytes that trickle in without completing a frame are a stall too.
            since = max(connected_at, self._latest_at or connected_at)
            if self.clock() - since > self.stall_timeout_s:
                raise _Stalled()

    def _read_available(
        self, response: http.client.HTTPResponse, parser: MultipartParser
    ) -> tuple[list[tuple[dict[str, str], bytes]], bool]:
        """One read (waiting up to the stall timeout), then whatever else has already
        arrived: the parts completed, and whether the stream ended."""
        complete: list[tuple[dict[str, str], bytes]] = []
        for attempt in range(_CATCH_UP_READS):
            if attempt and not _readable(self._socket):
                break
            try:
                data = response.read1(_READ_SIZE)
            except TimeoutError:
                raise _Stalled() from None
            if not data:
                return complete, True
            complete += parser.feed(data)
        return complete, False

    def _deliver(self, headers: dict[str, str], jpeg: bytes) -> None:
        received = time.time()
        counted = self.frames_received + self.frames_skipped + 1  # skipped ones count too
        sequence = int(_number(headers, "x-sequence", int, counted))
        capture = float(_number(headers, "x-timestamp", float, received))
        served = _number(headers, "x-served-timestamp", float, None)
        frame = StreamFrame(self.name, jpeg, sequence, capture, received, served)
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

    def _abort_connection(self) -> None:
        with self._condition:
            sock, self._socket = self._socket, None
        if sock is not None:  # shutdown also wakes a read blocked in another thread
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
