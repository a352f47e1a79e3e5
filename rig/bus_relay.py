"""The bus server's relay: python-can-remote's wire protocol, served from one thread.

python-can-remote's own server gives every client two threads and a `virtual` bus, and
copies each frame as a `can.Message` (a deepcopy) into a queue per client, which wakes
a thread that encodes it again. The rig's ~800 frames/s then cost a fifth of a core in
thread switches alone. Here one selector loop reads each frame once, stamps it, and
appends the same bytes to every other client's output, filtered by the client's own
``can_filters`` before anything is copied. The clients are python-can's unchanged
``remote`` interface.

What a client meets (python-can-remote's protocol, as its client speaks it):

- HTTP GET with the bus token as its path, upgraded to a WebSocket whose subprotocol is
  ``can.binary+json.v1`` where offered (else ``can.json.v1``); anything else is refused;
- a JSON ``bus_request`` first, answered with ``bus_response``; its ``config`` may hold
  ``can_filters`` and ``receive_own_messages``; periodic sends are refused with an error;
- then CAN frames both ways, binary records (or JSON ``message`` events), each stamped
  with the relay's clock when it arrived, as python-can's `virtual` bus does.

A client that stops reading (a frozen process) loses frames, as a CAN controller's full
receive FIFO does, once both its socket buffer and ``BACKLOG_BYTES`` are full; it never
holds up the others. With ``bridged`` (any python-can bus) the relay also carries frames
between its clients and that bus.

Error frames (``is_error_frame``) are the bus's, never a client's: they reach every
client whatever its filters, as SocketCAN's error mask is apart from its receive filters,
and one a client sends is dropped. A client may ask the bus to fail for a while
(``bus_fault``, rig/bus_faults.py): the relay then sends the error frames of an
error-passive or bus-off controller, and drops every frame while bus-off.
"""

from __future__ import annotations

import base64
import collections
import contextlib
import hashlib
import json
import logging
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable

import can

from . import bus_faults

log = logging.getLogger("uw3hil.bus")

BINARY = "can.binary+json.v1"
JSON = "can.json.v1"
RECORD = struct.Struct(">dIBB")  # timestamp, arbitration id, DLC, flags
RECORD_TYPE = 1
FLAGS = (
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "is_fd",
    "bitrate_switch",
    "error_state_indicator",
)  # bit 0, 1, 2, ... of the record's flags

TEXT, BINARY_FRAME, CLOSE, PING, PONG = 0x1, 0x2, 0x8, 0x9, 0xA
ACCEPT_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455's

MAX_REQUEST_BYTES = 8192
MAX_MESSAGE_BYTES = 65536
HANDSHAKE_TIMEOUT_S = 5.0
BACKLOG_BYTES = 65536
"""Unsent output kept per client beyond its socket buffer: ~2600 frames, 3 s of the rig's
traffic. A client further behind than that is not reading; newer frames are dropped for
it, so a resumed process does not act on seconds-old feedback."""
SOCKET_BUFFER_BYTES = 65536  # the kernel's share of the same bound
SWEEP_S = 0.5


class Refused(Exception):
    """An HTTP answer instead of the upgrade: status, reason, and a body saying why."""

    def __init__(self, status: int, reason: str, why: str) -> None:
        super().__init__(why)
        self.status, self.reason, self.why = status, reason, why


class ProtocolError(Exception):
    """A WebSocket the relay closes: its close code and reason."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code, self.reason = code, reason


class Client:
    """One connection: what came in, what waits to go out, and what it wants."""

    def __init__(self, sock: socket.socket, address: tuple) -> None:
        self.sock = sock
        self.address = address
        self.inbox = bytearray()
        self.outbox = bytearray()
        self.upgraded = False
        self.joined = False
        self.binary = True
        self.own = False
        self.filters: list[tuple[int, int, bool | None]] = []
        self.dropped = 0
        self.since = time.monotonic()
        self.closed = False

    def wants(self, arbitration_id: int, extended: bool) -> bool:
        """python-can's filter rule: any filter matching id and mask (and the ID kind,
        where the filter names one); no filters pass everything."""
        if not self.filters:
            return True
        return any(
            (kind is None or kind == extended) and not (can_id ^ arbitration_id) & mask
            for can_id, mask, kind in self.filters
        )

    def queue(self, data: bytes) -> None:
        if len(self.outbox) + len(data) > BACKLOG_BYTES:
            self.dropped += 1
            if self.dropped == 1:
                log.warning(
                    "client %s:%d is not reading: dropping frames for it", *self.address[:2]
                )
            return
        if self.dropped:
            log.info(
                "client %s:%d reads again (%d frames dropped)", *self.address[:2], self.dropped
            )
            self.dropped = 0
        self.outbox += data


def accept_key(key: str) -> str:
    return base64.b64encode(hashlib.sha1(key.encode() + ACCEPT_GUID).digest()).decode()


def ws_frame(opcode: int, payload: bytes) -> bytes:
    """A server's (unmasked) WebSocket frame."""
    n = len(payload)
    if n < 126:
        head = bytes((0x80 | opcode, n))
    elif n < 65536:
        head = struct.pack(">BBH", 0x80 | opcode, 126, n)
    else:
        head = struct.pack(">BBQ", 0x80 | opcode, 127, n)
    return head + payload


def unmask(data: bytes, mask: bytes) -> bytes:
    """XOR with the repeated 4-byte mask, as one integer operation, not a loop per byte."""
    n = len(data)
    key = (mask * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "little") ^ int.from_bytes(key, "little")).to_bytes(n, "little")


def next_ws_message(buffer: bytearray) -> tuple[int, bytes] | None:
    """Take one whole WebSocket frame off ``buffer``: (opcode, payload), or None for more."""
    if len(buffer) < 2:
        return None
    b1, b2 = buffer[0], buffer[1]
    if not b1 & 0x80 or b1 & 0x70:
        raise ProtocolError(1002, "fragmented frames and extensions are not served")
    length, at = b2 & 0x7F, 2
    if length == 126:
        if len(buffer) < 4:
            return None
        length, at = struct.unpack_from(">H", buffer, 2)[0], 4
    elif length == 127:
        if len(buffer) < 10:
            return None
        length, at = struct.unpack_from(">Q", buffer, 2)[0], 10
    if length > MAX_MESSAGE_BYTES:
        raise ProtocolError(1009, f"a message is at most {MAX_MESSAGE_BYTES} bytes")
    masked = bool(b2 & 0x80)
    end = at + (4 if masked else 0) + length
    if len(buffer) < end:
        return None
    payload = bytes(buffer[end - length : end])
    if masked:
        payload = unmask(payload, bytes(buffer[at : at + 4]))
    del buffer[:end]
    return b1 & 0x0F, payload


def record_of(message: can.Message) -> bytes:
    flags = sum(1 << bit for bit, name in enumerate(FLAGS) if getattr(message, name))
    head = RECORD.pack(message.timestamp, message.arbitration_id, message.dlc, flags)
    return bytes((RECORD_TYPE,)) + head + bytes(message.data)


def message_of(record: bytes) -> can.Message:
    timestamp, arbitration_id, dlc, flags = RECORD.unpack_from(record, 1)
    named = {name: bool(flags & (1 << bit)) for bit, name in enumerate(FLAGS)}
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arbitration_id,
        dlc=dlc,
        data=record[1 + RECORD.size :],
        **named,
    )


def json_event(kind: str, payload: object) -> bytes:
    return ws_frame(TEXT, json.dumps({"type": kind, "payload": payload}).encode())


def json_message(message: can.Message) -> dict:
    """A frame as python-can-remote's JSON protocol writes it."""
    out = {name: getattr(message, name) for name in FLAGS[:3]}
    out |= {
        "timestamp": message.timestamp,
        "arbitration_id": message.arbitration_id,
        "dlc": message.dlc,
        "data": list(message.data),
    }
    if message.is_fd:
        out |= {name: getattr(message, name) for name in FLAGS[3:]}
    return out


class BusRelay:
    """Listens on ``host:port``; admits clients whose request path ``admits``."""

    def __init__(
        self,
        host: str,
        port: int,
        admits: Callable[[str], bool],
        refused: Callable[[tuple], None] = lambda address: None,
        bridged: can.BusABC | None = None,
        channel_info: str = "uw3hil bus relay",
    ) -> None:
        self._admits, self._refused = admits, refused
        self._bridged = bridged
        self._channel_info = channel_info
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._listener = socket.create_server((host, port), family=family)
        self._listener.setblocking(False)
        self.server_port = self._listener.getsockname()[1]
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ)
        self._clients: dict[socket.socket, Client] = {}
        self._from_bridge: collections.deque[can.Message] = collections.deque(maxlen=4096)
        self._stopping = False
        self._fault: bus_faults.BusFault | None = None
        self.dropped_by_fault = 0
        """Frames lost to a bus-off asked for (`bus_faults`)."""
        self.error_frames_sent = 0

    # -- the loop ---------------------------------------------------------------

    def serve_forever(self) -> None:
        if self._bridged is not None:
            threading.Thread(target=self._read_bridge, name="bridge", daemon=True).start()
        next_sweep = time.monotonic() + SWEEP_S
        while not self._stopping:
            for key, events in self._selector.select(self._select_timeout()):
                if key.fileobj is self._listener:
                    self._accept()
                elif key.fileobj is self._wake_r:
                    self._drain_wake()
                else:
                    client = self._clients.get(key.fileobj)
                    if client is not None and events & selectors.EVENT_READ:
                        self._read(client)
            self._tick_fault()
            self._flush()
            if (now := time.monotonic()) >= next_sweep:
                next_sweep = now + SWEEP_S
                self._drop_slow_handshakes(now)
        for client in list(self._clients.values()):
            self._drop(client)
        self._selector.close()
        self._listener.close()

    def _select_timeout(self) -> float:
        if self._fault is None:
            return SWEEP_S
        return min(SWEEP_S, max(0.0, self._fault.next_at() - time.monotonic()))

    def _tick_fault(self) -> None:
        fault = self._fault
        if fault is None:
            return
        for message in fault.due(time.monotonic()):
            self._broadcast_error(message)
        if fault.over:
            log.warning("bus fault %s over: the bus is error-active again", fault.kind)
            self._fault = None

    def _broadcast_error(self, message: can.Message) -> None:
        message.timestamp = time.time()
        record = record_of(message)
        binary = ws_frame(BINARY_FRAME, record)
        as_json = json_event("message", json_message(message))
        for client in self._clients.values():
            if client.joined:
                client.queue(binary if client.binary else as_json)
        self.error_frames_sent += 1

    def _start_fault(self, client: Client, payload: object) -> None:
        try:
            fault = bus_faults.parse_request(payload, time.monotonic())
        except ValueError as exc:
            client.queue(json_event("error", str(exc)))
            return
        self._fault = fault
        log.warning(
            "bus fault asked by %s:%d: %s for %.1f s",
            *client.address[:2],
            fault.kind,
            fault.end - fault.start,
        )
        client.queue(
            json_event(
                bus_faults.EVENT,
                {"state": fault.kind.value, "duration_s": round(fault.end - fault.start, 3)},
            )
        )
        self._tick_fault()

    def shutdown(self) -> None:
        self._stopping = True
        self._wake_w.send(b"\0")

    def _accept(self) -> None:
        try:
            sock, address = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER_BYTES)
        self._clients[sock] = Client(sock, address)
        self._selector.register(sock, selectors.EVENT_READ)

    def _read(self, client: Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._gone(client, exc)
            return
        if not data:
            self._drop(client)
            return
        client.inbox += data
        try:
            if not client.upgraded:
                self._handshake(client)
            while client.upgraded and not client.closed:
                if (message := next_ws_message(client.inbox)) is None:
                    break
                self._on_message(client, *message)
        except Refused as refusal:
            self._answer_http(client, refusal)
        except ProtocolError as error:
            self._close(client, error.code, error.reason)

    def _flush(self) -> None:
        for client in list(self._clients.values()):
            if not client.outbox:
                continue
            try:
                sent = client.sock.send(client.outbox)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError as exc:
                self._gone(client, exc)
                continue
            del client.outbox[:sent]

    def _gone(self, client: Client, exc: OSError) -> None:
        """A client whose connection broke (a node stopped, or killed by a fault test):
        a line in the log, not a traceback."""
        log.info("client %s:%d went away (%s)", *client.address[:2], exc)
        self._drop(client)

    def _drop(self, client: Client) -> None:
        client.closed = True
        self._clients.pop(client.sock, None)
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(client.sock)
        client.sock.close()

    def _drop_slow_handshakes(self, now: float) -> None:
        for client in list(self._clients.values()):
            if not client.joined and now - client.since > HANDSHAKE_TIMEOUT_S:
                self._drop(client)

    # -- HTTP ---------------------------------------------------------------------

    def _handshake(self, client: Client) -> None:
        end = client.inbox.find(b"\r\n\r\n")
        if end < 0:
            if len(client.inbox) > MAX_REQUEST_BYTES:
                raise Refused(431, "Request Header Fields Too Large", "the request is too long")
            return
        head = bytes(client.inbox[:end]).decode("latin-1").split("\r\n")
        del client.inbox[: end + 4]
        method, path, *_ = [*head[0].split(" "), "", ""]
        headers = {}
        for line in head[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        if method != "GET":
            raise Refused(405, "Method Not Allowed", "only CAN clients (WebSocket GET) are served")
        if headers.get("upgrade", "").lower() != "websocket" or "sec-websocket-key" not in headers:
            raise Refused(404, "Not Found", "only CAN clients (WebSocket) are served here")
        if not self._admits(path):
            self._refused(client.address)
            raise Refused(401, "Unauthorized", "a valid bus token is needed as the URL path")
        offered = [p.strip() for p in headers.get("sec-websocket-protocol", JSON).split(",")]
        client.binary = BINARY in offered
        answer = (
            "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Accept: {accept_key(headers['sec-websocket-key'])}\r\n"
            f"Sec-WebSocket-Protocol: {BINARY if client.binary else JSON}\r\n\r\n"
        )
        client.outbox += answer.encode()
        client.upgraded = True

    def _answer_http(self, client: Client, refusal: Refused) -> None:
        body = (refusal.why + "\n").encode()
        head = (
            f"HTTP/1.1 {refusal.status} {refusal.reason}\r\nContent-Type: text/plain\r\n"
            f"Content-Length: {len(body)}\r\nConnection: close\r\n"
            + ("Allow: GET\r\n" if refusal.status == 405 else "")
            + "\r\n"
        )
        self._send_last(client, head.encode() + body)

    def _send_last(self, client: Client, data: bytes) -> None:
        """Whatever is queued, then ``data``, then the connection ends: one try, never a
        wait, so a client that does not read cannot hold up the relay."""
        with contextlib.suppress(OSError):
            client.sock.send(bytes(client.outbox) + data)
        self._drop(client)

    # -- WebSocket ------------------------------------------------------------------

    def _close(self, client: Client, code: int, reason: str) -> None:
        self._send_last(client, ws_frame(CLOSE, struct.pack(">H", code) + reason.encode()))

    def _on_message(self, client: Client, opcode: int, payload: bytes) -> None:
        if opcode == BINARY_FRAME and client.joined:
            if len(payload) < 1 + RECORD.size or payload[0] != RECORD_TYPE:
                client.queue(json_event("error", "a CAN record is 1, >dIBB, then the data"))
                return
            now = time.time()
            _, arbitration_id, dlc, flags = RECORD.unpack_from(payload, 1)
            stamped = bytes((RECORD_TYPE,)) + RECORD.pack(now, arbitration_id, dlc, flags)
            self._fan_out(client, stamped + payload[1 + RECORD.size :], arbitration_id, flags)
        elif opcode == TEXT:
            self._on_event(client, payload)
        elif opcode == PING:
            client.queue(ws_frame(PONG, payload))
        elif opcode == CLOSE:
            self._send_last(client, ws_frame(CLOSE, payload[:2]))
        elif opcode != PONG:
            raise ProtocolError(1003, "send a bus_request, then CAN frames")

    def _on_event(self, client: Client, payload: bytes) -> None:
        try:
            event = json.loads(payload)
            kind = event["type"]
        except (ValueError, TypeError, KeyError):
            client.queue(json_event("error", "an event is JSON with a 'type' and a 'payload'"))
            return
        if kind == "bus_request" and not client.joined:
            self._join(client, event.get("payload") or {})
        elif kind == "message" and client.joined:
            try:
                message = can.Message(**event["payload"])
            except (TypeError, ValueError, KeyError) as exc:
                client.queue(json_event("error", f"not a CAN message: {exc}"))
                return
            message.timestamp = time.time()
            record = record_of(message)
            self._fan_out(client, record, message.arbitration_id, record[14])
        elif kind == bus_faults.EVENT and client.joined:
            self._start_fault(client, event.get("payload"))
        elif kind in ("periodic_start", "periodic_stop"):
            client.queue(json_event("error", "periodic sends are not served: send each frame"))
        else:
            client.queue(json_event("error", f"unexpected {kind!r}: a bus_request, then frames"))

    def _join(self, client: Client, payload: dict) -> None:
        config = payload.get("config") or {}
        try:
            client.filters = [
                (int(f["can_id"]), int(f["can_mask"]), f.get("extended"))
                for f in config.get("can_filters") or ()
            ]
        except (TypeError, KeyError, ValueError):
            client.queue(
                json_event("error", "can_filters: a list of {can_id, can_mask[, extended]}")
            )
            return
        client.own = bool(config.get("receive_own_messages", False))
        client.joined = True
        client.queue(json_event("bus_response", {"channel_info": self._channel_info}))

    # -- the bus --------------------------------------------------------------------

    def _fan_out(
        self, sender: Client | None, record: bytes, arbitration_id: int, flags: int
    ) -> None:
        if flags & 4:  # an error frame from a client: the bus's own word, never a node's
            return
        if self._fault is not None and self._fault.dropping(time.monotonic()):
            self.dropped_by_fault += 1  # bus-off: nothing reaches anyone
            return
        extended = bool(flags & 1)
        binary = ws_frame(BINARY_FRAME, record)
        as_json = None
        for client in self._clients.values():
            if not client.joined or (client is sender and not client.own):
                continue
            if not client.wants(arbitration_id, extended):
                continue
            if client.binary:
                client.queue(binary)
            else:
                as_json = as_json or json_event("message", json_message(message_of(record)))
                client.queue(as_json)
        if self._bridged is not None and sender is not None:
            try:
                self._bridged.send(message_of(record), timeout=0.01)
            except can.CanError as exc:
                sender.queue(json_event("error", f"the bridged bus refused the frame: {exc}"))

    def _read_bridge(self) -> None:
        while not self._stopping:
            message = self._bridged.recv(SWEEP_S)
            if message is not None:
                self._from_bridge.append(message)
                self._wake_w.send(b"\0")

    def _drain_wake(self) -> None:
        with contextlib.suppress(BlockingIOError):
            self._wake_r.recv(4096)
        while self._from_bridge:
            message = self._from_bridge.popleft()
            if message.is_error_frame:  # the bridged controller's state: to every client
                self._broadcast_error(message)
                continue
            message.timestamp = time.time()
            record = record_of(message)
            self._fan_out(None, record, message.arbitration_id, record[14])
