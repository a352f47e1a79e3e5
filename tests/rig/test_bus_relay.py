"""The bus relay (rig/bus_relay.py) against python-can-remote's own client and
python-can's own rules: what one client sends, the others receive unchanged and stamped
with the relay's clock; filters pass what python-can's filters pass; a client that does
not read, or speaks nonsense, never holds up or corrupts the others."""

from __future__ import annotations

import json
import random
import socket
import struct
import threading
import time

import can
import pytest
from can_remote.protocol import RemoteProtocolBase
from can_remote.websocket import WebSocket, WebsocketClosed

from rig import bus_relay
from rig.bus_relay import BusRelay

from .conftest import TOKEN, url

HEARD_WITHIN_S = 2.0


def join(relay: BusRelay, **config) -> can.BusABC:
    return can.Bus(interface="remote", channel=url(relay), **config)


def heard(bus: can.BusABC, seconds: float = 0.3) -> list[can.Message]:
    out, deadline = [], time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        if (msg := bus.recv(left)) is not None:
            out.append(msg)
    return out


FRAMES = [
    can.Message(arbitration_id=0x100, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True),
    can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=4, is_extended_id=False),
    can.Message(
        arbitration_id=0x10,
        data=bytes(range(64)),
        is_fd=True,
        bitrate_switch=True,
        is_extended_id=False,
    ),
    can.Message(arbitration_id=0x1, data=b"", is_extended_id=False),
]


def test_every_other_client_receives_each_frame_unchanged_and_stamped(relay) -> None:
    with join(relay) as sender, join(relay) as a, join(relay) as b:
        before = time.time()
        for msg in FRAMES:
            sender.send(msg)
        got_a, got_b = heard(a, 1.0), heard(b, 1.0)
        after = time.time()
        assert heard(sender, 0.2) == []  # not its own, as python-can's virtual bus does
    for got in (got_a, got_b):
        assert len(got) == len(FRAMES)
        for sent, received in zip(FRAMES, got, strict=True):
            assert received.equals(sent, timestamp_delta=None), (sent, received)
            assert before <= received.timestamp <= after


def test_a_client_may_ask_for_its_own_frames(relay) -> None:
    with join(relay, receive_own_messages=True) as echoing:
        echoing.send(FRAMES[0])
        assert [m.arbitration_id for m in heard(echoing)] == [FRAMES[0].arbitration_id]


def test_filters_pass_what_python_cans_own_filters_pass(relay) -> None:
    filters = [
        {"can_id": 0x200, "can_mask": 0x7F0, "extended": False},
        {"can_id": 0x1F000000, "can_mask": 0x1F000000, "extended": True},
        {"can_id": 0x005, "can_mask": 0x00F},  # either kind
    ]
    rng = random.Random(7)
    frames = [
        can.Message(arbitration_id=rng.randrange(1 << (29 if ext else 11)), is_extended_id=ext)
        for ext in [rng.random() < 0.5 for _ in range(300)]
    ]
    oracle = can.Bus(interface="virtual", channel="oracle", can_filters=filters)
    try:
        expected = [m.arbitration_id for m in frames if oracle._matches_filters(m)]
    finally:
        oracle.shutdown()
    assert 0 < len(expected) < len(frames)
    with join(relay) as sender, join(relay, can_filters=filters) as filtered:
        for msg in frames:
            sender.send(msg)
        got = [m.arbitration_id for m in heard(filtered, 1.5)]
    assert got == expected


def test_unmasking_inverts_the_clients_masking() -> None:
    rng = random.Random(3)
    for n in [0, 1, 3, 4, 5, 23, 125, 126, 1000]:
        data, mask = rng.randbytes(n), rng.randbytes(4)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))  # RFC 6455, 5.3
        assert bus_relay.unmask(masked, mask) == data


def raw_client(relay: BusRelay, protocols: str = bus_relay.BINARY) -> socket.socket:
    """A WebSocket client by hand, for what python-can's client would never send."""
    sock = socket.create_connection(("127.0.0.1", relay.server_port), timeout=5.0)
    sock.sendall(
        f"GET /{TOKEN} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        f"Sec-WebSocket-Protocol: {protocols}\r\n\r\n".encode()
    )
    answer = b""
    while b"\r\n\r\n" not in answer:
        answer += sock.recv(1)
    assert answer.startswith(b"HTTP/1.1 101")
    assert b"s3pPLMBiTxaQ9kYGzzhZRbK+xOo=" in answer  # RFC 6455's worked example
    return sock


def send_ws(sock: socket.socket, opcode: int, payload: bytes) -> None:
    mask = b"\x11\x22\x33\x44"
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    n = len(payload)
    head = (
        bytes((0x80 | opcode, 0x80 | n)) if n < 126 else struct.pack(">BBH", 0x80 | opcode, 0xFE, n)
    )
    sock.sendall(head + mask + masked)


def read_ws(sock: socket.socket) -> tuple[int, bytes]:
    buffer = bytearray()
    while (message := bus_relay.next_ws_message(buffer)) is None:
        chunk = sock.recv(65536)
        assert chunk, "the relay closed the connection"
        buffer += chunk
    return message


def join_raw(sock: socket.socket, config: dict | None = None) -> None:
    request = {"type": "bus_request", "payload": {"config": config or {}}}
    send_ws(sock, bus_relay.TEXT, json.dumps(request).encode())
    _opcode, payload = read_ws(sock)
    assert json.loads(payload)["type"] == "bus_response"


def test_a_client_that_does_not_read_holds_up_no_one(relay) -> None:
    stalled = raw_client(relay)
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    join_raw(stalled)
    count = 20000  # ~500 kB: far beyond the stalled client's buffers and backlog
    with join(relay) as sender, join(relay) as listener:
        got = 0

        def listen() -> None:
            nonlocal got
            deadline = time.monotonic() + 30.0
            while got < count and time.monotonic() < deadline:
                if listener.recv(1.0) is not None:
                    got += 1

        thread = threading.Thread(target=listen)
        thread.start()
        for i in range(count):
            sender.send(can.Message(arbitration_id=i & 0x7FF, data=b"\0" * 8, is_extended_id=False))
        thread.join(35.0)
    stalled.close()
    assert got == count


@pytest.mark.parametrize(
    ("payload", "says"),
    [
        (b"{not json", "JSON"),
        (b'["a list"]', "JSON"),
        (b'{"type": "periodic_start", "payload": {}}', "periodic"),
        (b'{"type": "message", "payload": {"no_such_field": 1}}', "not a CAN message"),
        (b'{"type": "fly"}', "unexpected"),
    ],
)
def test_a_bad_event_gets_an_error_and_the_connection_carries_on(relay, payload, says) -> None:
    sock = raw_client(relay)
    join_raw(sock)
    send_ws(sock, bus_relay.TEXT, payload)
    opcode, answer = read_ws(sock)
    event = json.loads(answer)
    assert event["type"] == "error" and says in event["payload"]
    with join(relay) as other:  # still on the bus: it hears the next frame
        other.send(FRAMES[0])
        opcode, record = read_ws(sock)
    assert opcode == bus_relay.BINARY_FRAME and bus_relay.message_of(record).arbitration_id == 0x100
    sock.close()


def test_a_short_record_is_refused_and_not_relayed(relay) -> None:
    sock = raw_client(relay)
    join_raw(sock)
    with join(relay) as other:
        send_ws(sock, bus_relay.BINARY_FRAME, b"\x01\x00\x00")
        _opcode, answer = read_ws(sock)
        assert json.loads(answer)["type"] == "error"
        assert heard(other) == []
    sock.close()


def closing_reason(sock: socket.socket) -> tuple[int, str]:
    opcode, payload = read_ws(sock)
    assert opcode == bus_relay.CLOSE
    return struct.unpack(">H", payload[:2])[0], payload[2:].decode()


def test_frames_before_the_bus_request_close_the_connection(relay) -> None:
    sock = raw_client(relay)
    send_ws(sock, bus_relay.BINARY_FRAME, bus_relay.record_of(FRAMES[0]))
    code, reason = closing_reason(sock)
    assert code == 1003 and "bus_request" in reason
    sock.close()


def test_an_oversized_message_closes_the_connection(relay) -> None:
    sock = raw_client(relay)
    join_raw(sock)
    n = bus_relay.MAX_MESSAGE_BYTES + 1
    sock.sendall(struct.pack(">BBQ", 0x82, 0xFF, n) + b"\0\0\0\0")  # the header is enough
    code, reason = closing_reason(sock)
    assert code == 1009 and str(bus_relay.MAX_MESSAGE_BYTES) in reason
    sock.close()


def test_a_handshake_left_unfinished_is_dropped(relay, monkeypatch) -> None:
    monkeypatch.setattr(bus_relay, "HANDSHAKE_TIMEOUT_S", 0.2)
    sock = socket.create_connection(("127.0.0.1", relay.server_port), timeout=5.0)
    sock.sendall(b"GET /")  # and nothing more
    assert sock.recv(100) == b""  # closed by the relay
    sock.close()


def test_a_json_protocol_client_gets_frames_as_json(relay) -> None:
    websocket = WebSocket(url(relay), [bus_relay.JSON])
    assert websocket.protocol == bus_relay.JSON
    client = RemoteProtocolBase(websocket)
    client.send("bus_request", {"config": {}})
    assert client.recv(2.0)["type"] == "bus_response"
    with join(relay) as sender:
        client.send("message", {"arbitration_id": 0x42, "data": [1, 2], "is_extended_id": False})
        from_json = sender.recv(HEARD_WITHIN_S)
        sender.send(FRAMES[3])
        to_json = client.recv(HEARD_WITHIN_S)
    assert from_json.arbitration_id == 0x42 and bytes(from_json.data) == b"\x01\x02"
    assert to_json.equals(FRAMES[3], timestamp_delta=None)
    client.close()
    with pytest.raises(WebsocketClosed):
        while True:
            client.recv(2.0)


def test_a_bridged_bus_is_joined_both_ways() -> None:
    outside = can.Bus(interface="virtual", channel="bridge-test")
    bridged = can.Bus(interface="virtual", channel="bridge-test")
    server = BusRelay("127.0.0.1", 0, admits=lambda path: True, bridged=bridged)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        with can.Bus(interface="remote", channel=f"ws://127.0.0.1:{server.server_port}/") as c:
            outside.send(FRAMES[1])
            assert c.recv(HEARD_WITHIN_S).equals(FRAMES[1], timestamp_delta=None)
            c.send(FRAMES[0])
            assert outside.recv(HEARD_WITHIN_S).equals(
                FRAMES[0], timestamp_delta=None, check_channel=False
            )
    finally:
        server.shutdown()
        thread.join(5.0)
        outside.shutdown()
        bridged.shutdown()
