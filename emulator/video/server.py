"""Cameras over HTTP the way IP cameras serve them: MJPEG streams and JPEG snapshots.

    GET /cameras            JSON list: [{"name", "stream", "snapshot"}, ...]
    GET /cameras/N.mjpg     multipart/x-mixed-replace; boundary=uw3frame
    GET /cameras/N.jpg      the newest frame as one image/jpeg

Every frame (stream part or snapshot) carries ``X-Timestamp`` (capture time, seconds
since the epoch, 6 decimals), ``X-Sequence`` (the camera's frame counter) and
``X-Served-Timestamp`` (when this server began writing it, same clock). Each client has
its own thread that waits for the newest frame and writes it; a client that reads slowly
only ever blocks its own thread and skips frames, one that vanishes ends its thread
quietly, and the producer never waits for anyone.

No queue on the way out: the kernel's send buffer is bounded (``send_buffer_bytes``) and
a part is written only once the previous one has left it for the client
(``TCP_NOTSENT_LOWAT``), so what is written next is always the newest frame, never one
that waited behind another. A frame older than ``max_frame_age_s`` (when given) is not
streamed.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import select
import socket
import sys
import threading
import time
from collections.abc import Mapping
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from protocol.bearer import bearer_matches

from .frames import Frame, LatestFrame

log = logging.getLogger("uw3hil.emulator.video")

BOUNDARY = "uw3frame"
STREAM_CONTENT_TYPE = f"multipart/x-mixed-replace; boundary={BOUNDARY}"
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_PATH = re.compile(r"^/cameras/([A-Za-z0-9_-]{1,64})\.(mjpg|jpg)$")
# How often an idle stream thread looks up to see whether the server is stopping.
_IDLE_CHECK_S = 0.2
# How long a snapshot request waits for a camera's first frame before giving up.
_SNAPSHOT_WAIT_S = 1.0


def frame_headers(frame: Frame, served_time: float | None = None) -> dict[str, str]:
    """The per-frame headers of a stream part and of a snapshot; ``served_time`` (epoch s)
    defaults to now."""
    served = time.time() if served_time is None else served_time
    return {
        "Content-Type": "image/jpeg",
        "Content-Length": str(len(frame.jpeg)),
        "X-Timestamp": f"{frame.capture_time:.6f}",
        "X-Sequence": str(frame.sequence),
        "X-Served-Timestamp": f"{served:.6f}",
    }


def encode_part(frame: Frame, served_time: float | None = None) -> bytes:
    """One multipart part: delimiter line, headers, blank line, the JPEG, CRLF."""
    head = "".join(f"{k}: {v}\r\n" for k, v in frame_headers(frame, served_time).items())
    return f"--{BOUNDARY}\r\n{head}\r\n".encode("ascii") + frame.jpeg + b"\r\n"


def wait_drained(conn: socket.socket, timeout: float) -> bool:
    """Until every byte written to ``conn`` has left its send buffer for the peer (with
    ``TCP_NOTSENT_LOWAT`` of 1, "writable" means exactly that); False after ``timeout`` s."""
    poller = select.poll()
    poller.register(conn.fileno(), select.POLLOUT)
    events = poller.poll(timeout * 1000.0)
    return any(mask & (select.POLLOUT | select.POLLERR | select.POLLHUP) for _, mask in events)


def _fresh(frame: Frame, max_age_s: float | None) -> bool:
    return max_age_s is None or time.time() - frame.capture_time <= max_age_s


class MjpegServer:
    """Serves each camera of ``cameras`` (name -> `LatestFrame`) over HTTP on host:port.

    ``port=0`` picks a free port; read `port` after `start`. Binds loopback by default.
    With ``token``, a stream or a snapshot needs ``Authorization: Bearer <token>`` (the
    rig's bus token): no stranger can watch, nor take the slots the backend needs when it
    reconnects (the listing of names stays open). At most ``max_clients_per_camera``
    streams per camera (503 beyond), because each one costs a thread and a copy of the
    bandwidth.
    ``send_buffer_bytes`` bounds the kernel's send buffer per stream (Linux doubles it):
    about one VGA frame, so a write never commits more than the frame at hand; the next
    part waits until this one has left it. ``max_frame_age_s``: a frame whose capture is
    older than this when its turn comes is skipped (counted in `stale_skipped`); None
    streams every newest frame however old (a snapshot always gets the newest).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        cameras: Mapping[str, LatestFrame],
        max_clients_per_camera: int = 8,
        send_buffer_bytes: int | None = 32 * 1024,
        write_timeout_s: float = 10.0,
        max_frame_age_s: float | None = None,
        token: str | None = None,
    ) -> None:
        for name in cameras:
            if not _NAME.match(name):
                raise ValueError(f"camera name {name!r}: use 1-64 of A-Z a-z 0-9 _ -")
        if max_clients_per_camera < 1:
            raise ValueError(f"max_clients_per_camera must be >= 1, got {max_clients_per_camera}")
        self.host = host
        self.requested_port = port
        self.cameras = dict(cameras)
        self.max_clients_per_camera = max_clients_per_camera
        self.send_buffer_bytes = send_buffer_bytes
        self.write_timeout_s = write_timeout_s
        self.max_frame_age_s = max_frame_age_s
        self.token = token
        self.stale_skipped = 0  # frames not streamed because they were too old
        self.stopping = threading.Event()
        self._lock = threading.Lock()
        self._clients: dict[str, int] = dict.fromkeys(self.cameras, 0)
        self._connections: set[socket.socket] = set()
        self._httpd: _HTTPServer | None = None
        self._thread: threading.Thread | None = None

    # life cycle
    def start(self) -> MjpegServer:
        if self._httpd is not None:
            raise RuntimeError("MjpegServer already started")
        self.stopping.clear()
        self._httpd = _HTTPServer((self.host, self.requested_port), _Handler, self)
        self._thread = threading.Thread(
            target=self._httpd.serve_forever,
            kwargs={"poll_interval": 0.1},
            name=f"mjpeg-server:{self.port}",
            daemon=True,
        )
        self._thread.start()
        log.info("camera streams on http://%s:%d/cameras", self.host, self.port)
        return self

    def stop(self) -> None:
        """Stop accepting, end every stream now, and release the port."""
        httpd, self._httpd = self._httpd, None
        if httpd is None:
            return
        self.stopping.set()
        httpd.shutdown()
        with self._lock:
            connections = list(self._connections)
        for conn in connections:  # wakes a thread blocked writing to a stuck client
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
        httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def __enter__(self) -> MjpegServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        if self._httpd is None:
            raise RuntimeError("MjpegServer not started")
        return self._httpd.server_address[1]

    def url(self, camera: str, kind: str = "mjpg") -> str:
        """The URL of a camera's stream (``kind="mjpg"``) or snapshot (``"jpg"``)."""
        return f"http://{self.host}:{self.port}/cameras/{camera}.{kind}"

    def clients(self, camera: str) -> int:
        """Streams currently open on ``camera``."""
        with self._lock:
            return self._clients[camera]

    # bookkeeping used by the handlers
    def open_stream(self, camera: str, conn: socket.socket) -> bool:
        """Count a stream in on ``camera``; False when it has its limit already."""
        with self._lock:
            if self._clients[camera] >= self.max_clients_per_camera:
                return False
            self._clients[camera] += 1
            self._connections.add(conn)
            return True

    def close_stream(self, camera: str, conn: socket.socket) -> None:
        with self._lock:
            self._clients[camera] -= 1
            self._connections.discard(conn)

    def skipped_stale(self) -> None:
        with self._lock:
            self.stale_skipped += 1


class _HTTPServer(ThreadingHTTPServer):
    daemon_threads = True  # a stuck client must never keep the process alive
    allow_reuse_address = True  # restart on the same port while old sockets linger

    def __init__(self, address: tuple[str, int], handler: type, owner: MjpegServer) -> None:
        self.owner = owner
        super().__init__(address, handler)

    def handle_error(self, request: object, client_address: tuple[str, int]) -> None:
        # A client dropping mid-request is routine for a camera; anything else is a bug.
        if isinstance(sys.exc_info()[1], OSError):
            log.debug("camera client %s dropped", client_address, exc_info=True)
        else:
            log.exception("camera request from %s failed", client_address)


class _Handler(BaseHTTPRequestHandler):
    server: _HTTPServer
    server_version = "uw3hil-camera/1"

    def setup(self) -> None:
        # A client that stops reading for this long is treated as gone.
        self.timeout = self.server.owner.write_timeout_s
        super().setup()

    def log_message(self, format: str, *args: object) -> None:
        log.debug("%s %s", self.address_string(), format % args)

    def do_GET(self) -> None:
        owner = self.server.owner
        path = self.path.split("?", 1)[0]
        if path in ("/cameras", "/cameras/"):
            self._send_listing(owner)
            return
        match = _PATH.match(path)
        if match is None or match.group(1) not in owner.cameras:
            names = ", ".join(sorted(owner.cameras)) or "none"
            hint = f"try /cameras, /cameras/N.mjpg or /cameras/N.jpg with N one of: {names}"
            self._send_text(404, f"no such resource: {path}; {hint}")
            return
        name, kind = match.groups()
        if owner.token is not None and not bearer_matches(
            self.headers.get("Authorization"), owner.token
        ):
            self._send_text(401, "the camera streams need Authorization: Bearer <the bus token>")
            return
        try:
            if kind == "jpg":
                self._send_snapshot(name, owner.cameras[name])
            else:
                self._send_stream(name, owner)
        except OSError as exc:  # the client went away, or stop() cut it off: not an error
            log.debug("camera client %s ended: %s", self.address_string(), exc)

    def _send_listing(self, owner: MjpegServer) -> None:
        base = f"http://{owner.host}:{owner.port}/cameras"
        listing = [
            {"name": n, "stream": f"{base}/{n}.mjpg", "snapshot": f"{base}/{n}.jpg"}
            for n in owner.cameras
        ]
        self._send_body(200, "application/json", json.dumps(listing).encode())

    def _send_snapshot(self, name: str, source: LatestFrame) -> None:
        frame = source.latest() or source.wait_newer(0, _SNAPSHOT_WAIT_S)
        if frame is None:
            self._send_text(503, f"camera {name} has no frame yet; retry shortly")
            return
        self.send_response(200)
        for key, value in frame_headers(frame).items():
            self.send_header(key, value)
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(frame.jpeg)

    def _send_stream(self, name: str, owner: MjpegServer) -> None:
        conn = self.connection
        if not owner.open_stream(name, conn):
            limit = owner.max_clients_per_camera
            self._send_text(503, f"camera {name} already has {limit} streams (the limit)")
            return
        try:
            if owner.send_buffer_bytes:
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, owner.send_buffer_bytes)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NOTSENT_LOWAT, 1)
            self.send_response(200)
            self.send_header("Content-Type", STREAM_CONTENT_TYPE)
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.wfile.flush()
            self._pump(owner.cameras[name], owner)
        finally:
            owner.close_stream(name, conn)

    def _pump(self, source: LatestFrame, owner: MjpegServer) -> None:
        """Write the newest frame whenever there is one newer than the last one written and
        the last one has drained; frames published meanwhile are skipped, never queued."""
        sent = 0
        while not owner.stopping.is_set():
            frame = source.wait_newer(sent, _IDLE_CHECK_S)
            if frame is None:
                if source.closed:
                    return
                continue
            sent = frame.sequence
            if not _fresh(frame, owner.max_frame_age_s):
                owner.skipped_stale()
                continue
            self.connection.sendall(encode_part(frame))
            if not wait_drained(self.connection, owner.write_timeout_s):
                raise TimeoutError(f"the client took no data for {owner.write_timeout_s:g} s")

    def _send_text(self, status: int, text: str) -> None:
        self._send_body(status, "text/plain; charset=utf-8", (text + "\n").encode())

    def _send_body(self, status: int, content_type: str, body: bytes) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)
