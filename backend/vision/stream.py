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

Status, reconnection and the newest-frame slot: `backend.vision.reader`.
"""

from __future__ import annotations

import contextlib
import http.client
import select
import socket
import time
from collections.abc import Callable, Iterable
from typing import ClassVar
from urllib.parse import urlsplit

from protocol.bearer import bus_authorization

from .multipart import ChunkedDecoder, MultipartParser, StreamError, boundary_of
from .reader import Listener, SourceStream, Stalled, StreamFrame

__all__ = ["CameraStream", "MultipartParser", "StreamError", "StreamFrame", "boundary_of"]
_READ_SIZE = 64 * 1024
# Reads of what has already arrived before the newest complete part is handed on: enough
# to empty a receive buffer of a few frames, bounded so that a camera faster than this
# reader still gets its frames delivered.
_CATCH_UP_READS = 8
RECEIVE_BUFFER_BYTES = 64 * 1024  # Linux doubles it: two or three VGA frames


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


class CameraStream(SourceStream):
    """Reads one camera's MJPEG stream on a daemon thread, started at construction
    (`SourceStream` for the status, listeners and reconnection)."""

    kind = "mjpeg"
    errors: ClassVar[tuple[type[Exception], ...]] = (
        OSError,
        http.client.HTTPException,
        StreamError,
        ValueError,
    )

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
        super().__init__(
            url,
            name,
            stall_timeout_s,
            reconnect_s,
            clock,
            max_backoff_s=max_backoff_s,
            listeners=listeners,
        )
        self.url = url
        self.receive_buffer_bytes = receive_buffer_bytes
        self._socket: socket.socket | None = None
        self._start()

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
        # A chunked body is read raw and unframed here (`ChunkedDecoder` says why).
        chunks = ChunkedDecoder() if response.chunked else None
        self._set_phase("streaming")
        connected_at = self.clock()
        while not self._closed.is_set():
            complete, ended = self._read_available(response, parser, chunks)
            if complete:
                self.frames_skipped += len(complete) - 1
                self._deliver_part(*complete[-1])
            if ended:
                return
            # Bytes that trickle in without completing a frame are a stall too.
            since = max(connected_at, self._latest_at or connected_at)
            if self.clock() - since > self.stall_timeout_s:
                raise Stalled()

    def _read_available(
        self,
        response: http.client.HTTPResponse,
        parser: MultipartParser,
        chunks: ChunkedDecoder | None = None,
    ) -> tuple[list[tuple[dict[str, str], bytes]], bool]:
        """One read (waiting up to the stall timeout), then whatever else has already
        arrived: the parts completed, and whether the stream ended."""
        complete: list[tuple[dict[str, str], bytes]] = []
        for attempt in range(_CATCH_UP_READS):
            if attempt and not _readable(self._socket):
                break
            try:
                if chunks is None:
                    data = response.read1(_READ_SIZE)
                else:  # raw: whatever has arrived, framing and all
                    data = response.fp.read1(_READ_SIZE) if response.fp else b""
            except TimeoutError:
                raise Stalled() from None
            if not data:
                return complete, True
            if chunks is not None:
                data = chunks.feed(data)
                if chunks.done:
                    return complete + parser.feed(data), True
            complete += parser.feed(data)
        return complete, False

    def _deliver_part(self, headers: dict[str, str], jpeg: bytes) -> None:
        received = time.time()
        counted = self.frames_received + self.frames_skipped + 1  # skipped ones count too
        sequence = int(_number(headers, "x-sequence", int, counted))
        capture = _number(headers, "x-timestamp", float, None)
        served = _number(headers, "x-served-timestamp", float, None)
        self._deliver(
            StreamFrame(
                self.name,
                jpeg,
                sequence,
                received if capture is None else float(capture),
                received,
                served,
                "receipt" if capture is None else "camera",
            )
        )

    def _abort_connection(self) -> None:
        with self._condition:
            sock, self._socket = self._socket, None
        if sock is not None:  # shutdown also wakes a read blocked in another thread
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
