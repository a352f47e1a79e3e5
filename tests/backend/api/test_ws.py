"""The page's WebSocket (docs/api.md) against a real emulator, backend and camera streams:
the handshake (tokens, origins), the state push, commands and their acks and errors,
bad messages, and the camera frame relay down to a slow client over a real socket.

The rig of this module reads two MJPEG streams from an in-process camera source
(`emulator.video.server.MjpegServer`) that publishes known JPEG bytes, so the relayed
frames can be compared byte for byte with what the cameras sent. Every socket is read by
a background thread into a queue (`WsClient`), so no wait in a test can hang.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import queue
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import pytest
import uvicorn
from starlette.testclient import WebSocketDenialResponse
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect as ws_connect

from backend.api import video as video_module
from backend.api.app import create_app
from backend.config import StreamsConfig
from emulator.video.frames import LatestFrame
from emulator.video.server import MjpegServer
from protocol.messages import ControllerState

from .conftest import (
    MOVED_RAD,
    MOVING_SPEED_RAD_S,
    TOKENS,
    UNKNOWN_TOKEN,
    Api,
    Rig,
    assert_ended_by,
    assert_stopped_for_good,
    backend_config,
    start_assisted_motion,
    start_rig,
    wait_for,
)

WS_PATH = "/api/v1/ws"
SUBPROTOCOL = "uw3hil.v1"
OWN_ORIGIN = "http://127.0.0.1:8080"  # the origin of the station's bound address (default)
MESSAGE_TIMEOUT_S = 5.0
STATE_MESSAGES = 5
TELEOP_PERIOD_S = 0.1  # 10 Hz, above the documented 5 Hz
TELEOP_SPEED_RAD_S = 0.1

FRAME_HEADER = struct.Struct(">4sBBHIdd")  # docs/api.md: 28 bytes, big-endian
FRAME_TIMES = struct.Struct(">dd")  # version 2: served by the camera, received by the backend
MAX_FRAME_AGE_S = 0.5  # [backend.streams] max_frame_age_s, the default
STALE_OFFSET_S = -10.0  # frames stamped this far in the past are stale
ACK_WATCH_S = 0.5  # how long a client that does not ack is watched for frames
STALE_WATCH_S = 1.0  # how long a client is watched while the cameras send stale frames
CAMERAS = ("left", "right")
SOURCE_FPS = 20.0
SMALL_FRAME_PX = (120, 160)  # rows, columns of the synthetic images
LARGE_FRAME_PX = (360, 480)  # ~200 kB as JPEG: a few fill the kernel's socket buffers
FRAMES_TO_CHECK = 6  # per camera
VIDEO_OFF_WATCH_S = 1.0
SLOW_CLIENT_PAUSE_S = 3.0
SLOW_CLIENT_RCVBUF = 64 * 1024
SLOW_CLIENT_MAX_QUEUE = 2
UVICORN_HIGH_WATER_BYTES = 64 * 1024  # asyncio's default write buffer limit


# -- a camera source with known frames ---------------------------------------------------------


def synthetic_jpegs(shape: tuple[int, int], count: int, seed: int) -> list[bytes]:
    """Noise images: incompressible, so each JPEG is about as large as the image."""
    rng = np.random.default_rng(seed)
    images = (rng.integers(0, 256, (*shape, 3), dtype=np.uint8) for _ in range(count))
    return [
        cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes() for image in images
    ]


def with_comment(jpeg: bytes, text: str) -> bytes:
    """The JPEG with a COM segment after SOI: still a valid image, and unique per frame."""
    payload = text.encode("ascii")
    return jpeg[:2] + b"\xff\xfe" + struct.pack(">H", len(payload) + 2) + payload + jpeg[2:]


@dataclass(frozen=True)
class Sent:
    jpeg: bytes
    x_timestamp: str  # the part header, as the camera wrote it


class CameraSource:
    """Two cameras publishing JPEGs at SOURCE_FPS, each frame's bytes unique (a pool of
    images, told apart by a comment segment), remembering every frame sent."""

    def __init__(self) -> None:
        self.small = synthetic_jpegs(SMALL_FRAME_PX, 4, seed=1)
        self.large = synthetic_jpegs(LARGE_FRAME_PX, 4, seed=2)
        self.pool = self.small
        self.frames = {name: LatestFrame() for name in CAMERAS}
        self.sent: dict[str, dict[int, Sent]] = {name: {} for name in CAMERAS}
        self.capture_offset_s = 0.0  # added to the capture time: < 0 makes stale frames
        self.server = MjpegServer(cameras=self.frames)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera-source", daemon=True)

    def start(self) -> CameraSource:
        self.server.start()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()

    def sequence(self, camera: str) -> int:
        return self.frames[camera].sequence

    def _run(self) -> None:
        for k in itertools.count():
            if self._stop.wait(1.0 / SOURCE_FPS):
                return
            pool = self.pool
            for name, holder in self.frames.items():
                jpeg = with_comment(pool[k % len(pool)], f"{name} {k}")
                frame = holder.publish(jpeg, time.time() + self.capture_offset_s)
                self.sent[name][frame.sequence] = Sent(frame.jpeg, f"{frame.capture_time:.6f}")


@pytest.fixture(scope="module")
def source() -> Iterator[CameraSource]:
    source = CameraSource().start()
    try:
        yield source
    finally:
        source.stop()


@pytest.fixture(scope="module")
def rig(source: CameraSource) -> Iterator[Rig]:
    """This module's rig reads the source's two streams (overrides conftest's `rig`)."""
    streams = StreamsConfig(
        enabled=True, left=source.server.url("left"), right=source.server.url("right")
    )
    rig = start_rig(backend_config(streams=streams))
    try:
        assert wait_for(
            lambda: all(s.status == "live" for s in rig.backend.streams.values()), 10.0
        ), "the backend does not see the camera streams"
        yield rig
    finally:
        rig.close()


# -- a WebSocket read in the background ----------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    camera: str
    version: int
    reserved: int
    sequence: int
    capture_time: float
    relay_time: float
    jpeg: bytes
    served_time: float | None = None  # version 2 only
    received_time: float | None = None

    @classmethod
    def parse(cls, data: bytes) -> Frame:
        magic, version, camera, reserved, sequence, capture, relay = FRAME_HEADER.unpack_from(data)
        assert magic == b"UW3F", magic
        assert version in (1, 2), version
        if version == 1:
            jpeg = data[FRAME_HEADER.size :]
            return cls(CAMERAS[camera], version, reserved, sequence, capture, relay, jpeg)
        served, received = FRAME_TIMES.unpack_from(data, FRAME_HEADER.size)
        jpeg = data[FRAME_HEADER.size + FRAME_TIMES.size :]
        return cls(
            CAMERAS[camera], version, reserved, sequence, capture, relay, jpeg, served, received
        )

    def ack(self) -> dict:
        return {"type": "frame_ack", "camera": self.camera, "sequence": self.sequence}


class WsClient:
    """One WebSocket session (TestClient's or a real one) pumped by a reader thread."""

    def __init__(
        self,
        receive: Callable[[], Any],
        send_text: Callable[[str], None],
        send_bytes: Callable[[bytes], None],
        auto_ack: bool = False,
    ) -> None:
        self._send_text, self._send_bytes = send_text, send_bytes
        self.auto_ack = auto_ack  # acknowledge each frame as it is read, as the page does
        self.messages: queue.Queue[dict | Frame] = queue.Queue()
        self.states = 0
        self.frames = 0
        self._receive = receive
        self._reading = threading.Event()
        self._reading.set()
        self._thread = threading.Thread(target=self._pump, name="ws-reader", daemon=True)
        self._thread.start()

    def pause(self) -> None:
        """Stop reading (after the message being read, if any) and forget what was read."""
        self._reading.clear()
        with contextlib.suppress(queue.Empty):
            while True:
                self.messages.get_nowait()

    def resume(self) -> None:
        self._reading.set()

    def _pump(self) -> None:
        with contextlib.suppress(Exception):  # the session closed: the reader ends
            while True:
                self._reading.wait()
                data = self._receive()
                if data is None:
                    return
                if isinstance(data, bytes):
                    self.frames += 1
                    frame = Frame.parse(data)
                    if self.auto_ack:
                        self.send(frame.ack())
                    self.messages.put(frame)
                else:
                    message = json.loads(data)
                    self.states += message.get("type") == "state"
                    self.messages.put(message)

    def send(self, message: dict | str | bytes) -> None:
        if isinstance(message, bytes):
            self._send_bytes(message)
        else:
            self._send_text(message if isinstance(message, str) else json.dumps(message))

    def next(self, timeout: float = MESSAGE_TIMEOUT_S) -> dict | Frame:
        try:
            return self.messages.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"no message within {timeout} s") from None

    def wait(self, predicate: Callable[[Any], bool], timeout: float = MESSAGE_TIMEOUT_S) -> Any:
        """The first message (JSON dict or Frame) that satisfies ``predicate``; the others
        before it are dropped."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"no matching message within {timeout} s")
            message = self.next(remaining)
            if predicate(message):
                return message

    def wait_type(self, kind: str, timeout: float = MESSAGE_TIMEOUT_S) -> dict:
        return self.wait(lambda m: isinstance(m, dict) and m.get("type") == kind, timeout)

    def reply(self, ident: Any, timeout: float = MESSAGE_TIMEOUT_S) -> dict:
        """The ack or error of the command with ``id`` ``ident``."""
        return self.wait(
            lambda m: (
                isinstance(m, dict) and m.get("type") in ("ack", "error") and m.get("id") == ident
            ),
            timeout,
        )

    def ping(self, t: Any) -> dict:
        self.send({"type": "ping", "t": t})
        return self.wait(
            lambda m: isinstance(m, dict) and m.get("type") == "pong" and m.get("t") == t
        )


def _testclient_receive(session: Any) -> Callable[[], Any]:
    def receive() -> Any:
        message = session.receive()
        if message["type"] == "websocket.close":  # the server closed it: say how
            return json.dumps({"type": "closed", "code": message.get("code")})
        if message["type"] != "websocket.send":
            return None
        return message.get("bytes") if message.get("bytes") is not None else message["text"]

    return receive


@contextlib.contextmanager
def open_ws(
    api: Api,
    who: str | None,
    *,
    how: str = "subprotocol",
    token: str | None = None,
    headers: dict[str, str] | None = None,
    video: bool = False,
) -> Iterator[tuple[WsClient, dict]]:
    """A WebSocket of ``who`` (or of a raw ``token``), the token offered as browsers do
    (subprotocol) or in the Authorization header; yields the client and its hello.
    Without ``video`` the client turns the frames off first (less to relay and read)."""
    secret = token if who is None else TOKENS[who][1]
    subprotocols, extra = [SUBPROTOCOL], dict(headers or {})
    if secret is not None:
        if how == "subprotocol":
            subprotocols.append(f"bearer.{secret}")
        else:
            extra["authorization"] = f"Bearer {secret}"
    with api.client.websocket_connect(WS_PATH, subprotocols=subprotocols, headers=extra) as ws:
        client = WsClient(_testclient_receive(ws), ws.send_text, ws.send_bytes)
        hello = client.next()
        if not video:
            client.send({"type": "video", "enabled": False, "id": "no-video"})
            assert client.reply("no-video")["type"] == "ack"
        yield client, hello


def refusal(api: Api, **kwargs: Any) -> WebSocketDenialResponse:
    """The HTTP answer that refused the handshake."""
    with pytest.raises(WebSocketDenialResponse) as refused, open_ws(api, **kwargs):
        pass
    return refused.value


def ws_audit(api: Api) -> list[dict]:
    return [e for e in api.audit() if e["channel"] == "ws"]


# -- the handshake ----------------------------------------------------------------------------


def test_hello_then_state_with_the_token_as_a_subprotocol(api: Api) -> None:
    with api.client.websocket_connect(
        WS_PATH, subprotocols=[SUBPROTOCOL, f"bearer.{TOKENS['viewer'][1]}"]
    ) as ws:
        # The token is offered, never echoed back: the accepted subprotocol is the API's.
        assert ws.accepted_subprotocol == SUBPROTOCOL
        client = WsClient(_testclient_receive(ws), ws.send_text, ws.send_bytes)
        hello = client.next()
        assert hello["type"] == "hello"
        assert hello["principal"] == {"name": "viewer", "role": "viewer"}
        cameras = api.ok("GET", "/cameras", "viewer")
        for side in CAMERAS:
            calibration = {k: v for k, v in cameras[side].items() if k != "stream"}
            assert calibration.items() <= hello["cameras"][side].items()
            assert hello["cameras"][side]["stream"]["status"] == "live"
        assert hello["limits"]["ws_max_message_bytes"] == 4096
        states = [client.wait_type("state") for _ in range(STATE_MESSAGES)]
    times = [s["time"] for s in states]
    assert all(b > a for a, b in itertools.pairwise(times))
    for state in states:
        assert {
            "controller",
            "joints",
            "tcp",
            "mode",
            "activity",
            "link",
            "loop",
            "cameras",
            "control",
            "fault",
            "hint",
            "pending_plan",
            "last_result",
        } <= set(state)
        assert len(state["joints"]) == 6
        assert state["cameras"]["left"]["status"] == "live"
    positions = [j["position_rad"] for j in states[-1]["joints"]]
    assert np.allclose(positions, api.rig.q(), atol=1e-3), "the state is not the arm's"


def test_the_authorization_header_works_too(api: Api) -> None:
    with open_ws(api, "op", how="header") as (client, hello):
        assert hello["principal"] == {"name": "op", "role": "operator"}
        assert client.wait_type("state")["type"] == "state"


@pytest.mark.parametrize(
    ("how", "token"),
    [("subprotocol", UNKNOWN_TOKEN), ("header", UNKNOWN_TOKEN), ("subprotocol", None)],
    ids=["unknown-subprotocol-token", "unknown-header-token", "no-token"],
)
def test_a_bad_token_is_refused_at_the_handshake(api: Api, how: str, token: str | None) -> None:
    refused = refusal(api, who=None, how=how, token=token)
    assert refused.status_code == 401
    assert refused.json()["error"] == "unauthorized"
    assert UNKNOWN_TOKEN not in refused.text
    entry = ws_audit(api)[0]
    assert (entry["principal"], entry["command"], entry["result"]) == (None, "connect", "refused")


@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1:8080.evil"])
def test_a_foreign_origin_is_refused(api: Api, origin: str) -> None:
    refused = refusal(api, who="op", headers={"origin": origin})
    assert refused.status_code == 403
    assert refused.json()["error"] == "forbidden"


def test_a_rebound_name_is_not_the_own_origin(api: Api) -> None:
    """DNS rebinding: a page at evil.example:8080 whose name now points at the station
    sends a Host and an Origin that agree. Agreeing is not enough: the bound address is."""
    headers = {"origin": "http://evil.example:8080", "host": "evil.example:8080"}
    refused = refusal(api, who="op", headers=headers)
    assert refused.status_code == 403
    assert "allowed_origins" in refused.json()["detail"]


@pytest.mark.parametrize("origin", [OWN_ORIGIN, "http://station.example"])
def test_the_own_and_configured_origins_are_accepted(
    make_api: Callable[..., Api], origin: str
) -> None:
    api = make_api(allowed_origins=["http://station.example"])
    with open_ws(api, "viewer", headers={"origin": origin}) as (_, hello):
        assert hello["type"] == "hello"


# -- commands ------------------------------------------------------------------------------------


def test_teleop_over_ws_reaches_the_arm_and_the_connection_outlives_the_deadman(
    api: Api,
) -> None:
    """Routing, acks and audit; the deadman itself is the loop's (test_loop.py)."""
    api.ready("op", "teleop")
    q0 = api.rig.q()
    with open_ws(api, "op") as (client, _), api.rig.watch() as watch:
        for ident in range(15):
            client.send(
                {
                    "type": "teleop",
                    "id": ident,
                    "velocities_rad_s": [TELEOP_SPEED_RAD_S, 0, 0, 0, 0, 0],
                }
            )
            time.sleep(TELEOP_PERIOD_S)
        acks = [client.reply(ident) for ident in range(15)]
        # No more messages: the deadman ends the motion, and the connection stays open.
        assert wait_for(lambda: api.state()["activity"] == "hold", 5.0)
        assert client.ping("after")["t"] == "after"
    assert all(a["type"] == "ack" and a["command"] == "teleop" for a in acks)
    assert watch.max_speed > MOVING_SPEED_RAD_S
    assert api.rig.q()[0] - q0[0] > MOVED_RAD
    teleops = [e for e in ws_audit(api) if e["command"] == "teleop"]
    assert len(teleops) == 15
    assert all(
        (e["principal"], e["role"], e["result"]) == ("op", "operator", "ok") for e in teleops
    )
    assert teleops[0]["params"]["velocities_rad_s"][0] == TELEOP_SPEED_RAD_S


@pytest.mark.parametrize(("who", "error"), [("op2", "not_in_control"), ("viewer", "forbidden")])
def test_teleop_without_the_lock_is_an_error_and_the_connection_stays(
    api: Api, who: str, error: str
) -> None:
    api.ready("op", "teleop")
    with open_ws(api, who) as (client, _), api.rig.watch() as watch:
        client.send(
            {"type": "teleop", "id": "t-1", "velocities_rad_s": [TELEOP_SPEED_RAD_S, 0, 0, 0, 0, 0]}
        )
        answer = client.reply("t-1")
        time.sleep(0.3)
        assert client.ping(42)["t"] == 42
    assert answer["type"] == "error" and answer["error"] == error
    assert isinstance(answer["detail"], str) and answer["detail"]
    watch.assert_still()
    entry = next(e for e in ws_audit(api) if e["command"] == "teleop")
    assert (entry["principal"], entry["result"]) == (who, "refused")


def test_a_viewers_stop_over_ws_stops_a_motion(api: Api) -> None:
    with open_ws(api, "viewer") as (client, _):
        motion = start_assisted_motion(api)
        client.send({"type": "stop", "id": "halt"})
        ack = client.reply("halt")
        assert_stopped_for_good(api)
    assert_ended_by(api, motion, "stop by viewer")
    assert ack == {"type": "ack", "id": "halt", "command": "stop", "detail": ack["detail"]}
    entry = next(e for e in ws_audit(api) if e["command"] == "stop")
    assert (entry["principal"], entry["role"], entry["result"]) == ("viewer", "viewer", "ok")


def test_a_viewers_estop_over_ws_latches_the_controller(api: Api) -> None:
    api.ready("op", "teleop")
    with open_ws(api, "viewer") as (client, _):
        client.send({"type": "estop", "id": 9})
        ack = client.reply(9)
        assert wait_for(lambda: api.rig.controller_state() == ControllerState.ESTOP, 3.0)
        state = client.wait(
            lambda m: (
                isinstance(m, dict)
                and m.get("type") == "state"
                and m["controller"]["state"] == "ESTOP"
            )
        )
    assert ack["type"] == "ack" and ack["command"] == "estop"
    assert "Enable" in state["hint"]
    entry = next(e for e in ws_audit(api) if e["command"] == "estop")
    assert (entry["principal"], entry["result"]) == ("viewer", "ok")


BAD_MESSAGES: list[tuple[str, str | bytes, str]] = [
    # (id, what is sent, the error kind)
    ("malformed-json", '{"type": "teleop", "velocities_rad_s": [0.1', "invalid"),
    ("nan-constant", "NaN", "invalid"),
    ("nan-in-teleop", '{"type": "teleop", "velocities_rad_s": [NaN, 0, 0, 0, 0, 0]}', "invalid"),
    (
        "infinity-in-teleop",
        '{"type": "teleop", "velocities_rad_s": [0, Infinity, 0, 0, 0, 0]}',
        "invalid",
    ),
    ("not-an-object", "[1, 2, 3]", "invalid"),
    ("a-string", '"teleop"', "invalid"),
    ("no-type", '{"velocities_rad_s": [0.1, 0, 0, 0, 0, 0]}', "invalid"),
    ("unknown-type", '{"type": "dance"}', "invalid"),
    ("binary", b"\x00\x01binary\xff", "invalid"),
    ("oversize", json.dumps({"type": "teleop", "pad": "x" * 5000}), "too_large"),
    ("five-velocities", '{"type": "teleop", "velocities_rad_s": [0.1, 0, 0, 0, 0]}', "invalid"),
    ("over-the-limit", '{"type": "teleop", "velocities_rad_s": [0.5, 0, 0, 0, 0, 0]}', "invalid"),
    (
        "unknown-field",
        '{"type": "teleop", "velocities_rad_s": [0.1, 0, 0, 0, 0, 0], "x": 1}',
        "invalid",
    ),
    ("video-bad-field", '{"type": "video", "enabled": "yes"}', "invalid"),
]


def test_bad_messages_get_an_error_and_the_connection_stays_usable(api: Api) -> None:
    """As the operator in control with the arm enabled, so a slip would move it; a second
    page keeps getting state all along."""
    api.ready("op", "teleop")
    with (
        open_ws(api, "op") as (client, _),
        open_ws(api, "viewer") as (other, _),
        api.rig.watch() as watch,
    ):
        for n, (name, message, error) in enumerate(BAD_MESSAGES):
            client.send(message)
            answer = client.wait_type("error")
            assert answer["error"] == error, (name, answer)
            assert answer["id"] is None, name
            assert isinstance(answer["detail"], str) and answer["detail"], name
            assert client.ping(n)["t"] == n, name  # still usable
            seen = other.states
            assert wait_for(lambda seen=seen: other.states > seen, MESSAGE_TIMEOUT_S), name
        # With an id, the error names it.
        client.send({"type": "teleop", "id": "bad", "velocities_rad_s": [0.5, 0, 0, 0, 0, 0]})
        answer = client.reply("bad")
        assert answer["error"] == "invalid" and "joint 1" in answer["detail"]
        assert "0.262" in answer["detail"]
        time.sleep(0.3)
    watch.assert_still()
    state = api.state()
    assert (state["mode"], state["activity"], state["control"]["holder"]) == (
        "teleop",
        "hold",
        "op",
    )


FLOOD_RATE = 5.0  # messages/s allowed in the flood tests: the lowest the config takes
FLOOD_MESSAGES = 60  # sent back to back: the budget refills one per 0.2 s meanwhile


def test_a_flooding_client_is_told_then_disconnected_and_the_others_go_on(
    make_api: Callable[..., Api],
) -> None:
    api = make_api(ws_max_messages_per_s=FLOOD_RATE)
    with open_ws(api, "viewer") as (flooder, hello), open_ws(api, "viewer") as (other, _):
        assert hello["limits"]["ws_max_messages_per_s"] == FLOOD_RATE
        for t in range(FLOOD_MESSAGES):
            flooder.send({"type": "ping", "t": t})
        limited = flooder.wait(lambda m: isinstance(m, dict) and m.get("error") == "rate_limited")
        closed = flooder.wait_type("closed")
        assert "messages/s" in limited["detail"] and "stop" in limited["detail"]
        assert closed["code"] == 1008
        assert other.ping("still here")["t"] == "still here"
        seen = other.states
        assert wait_for(lambda: other.states > seen, MESSAGE_TIMEOUT_S)


def test_a_stop_over_the_message_budget_is_still_obeyed(make_api: Callable[..., Api]) -> None:
    api = make_api(ws_max_messages_per_s=FLOOD_RATE)
    with open_ws(api, "viewer") as (client, _):
        motion = start_assisted_motion(api)
        for t in range(int(FLOOD_RATE) + 1):  # the budget in hand, and over it
            client.send({"type": "ping", "t": t})
        client.send({"type": "stop", "id": "halt"})
        ack = client.reply("halt")
        assert_stopped_for_good(api)
    assert ack["type"] == "ack" and ack["command"] == "stop"
    assert_ended_by(api, motion, "stop by viewer")


def test_commands_refused_for_bad_fields_are_audited(api: Api) -> None:
    api.ready("op", "teleop")
    with open_ws(api, "op") as (client, _):
        client.send({"type": "teleop", "id": 1, "velocities_rad_s": [0.1, 0, 0, 0, 0]})
        assert client.reply(1)["type"] == "error"
    api.post("/teleop", "op", json={"velocities_rad_s": [0.1, 0, 0, 0, 0]})
    channels = {e["channel"] for e in api.audit() if e["command"] == "teleop"}
    assert channels == {"ws", "rest"}


# -- camera frames --------------------------------------------------------------------------------


def frames_of(client: WsClient, per_camera: int) -> dict[str, list[Frame]]:
    got: dict[str, list[Frame]] = {name: [] for name in CAMERAS}

    def enough(message: Any) -> bool:
        if isinstance(message, Frame):
            got[message.camera].append(message)
        return all(len(frames) >= per_camera for frames in got.values())

    client.wait(enough, timeout=10.0)
    return got


def test_frames_are_relayed_with_the_documented_header_and_the_cameras_bytes(
    api: Api, source: CameraSource
) -> None:
    with open_ws(api, "viewer", video=True) as (client, _):
        got = frames_of(client, FRAMES_TO_CHECK)
    for camera, frames in got.items():
        sequences = [f.sequence for f in frames]
        assert sequences == sorted(set(sequences)), "frames repeated or out of order"
        for frame in frames:
            sent = source.sent[camera][frame.sequence]
            assert (frame.version, frame.reserved) == (1, 0)
            assert frame.jpeg == sent.jpeg, "the JPEG was not relayed byte for byte"
            assert frame.capture_time == float(sent.x_timestamp)
            assert frame.relay_time >= frame.capture_time  # one host, one clock


def test_the_newest_frame_over_rest_is_the_cameras(api: Api, source: CameraSource) -> None:
    response = api.get("/cameras/right/frame.jpg", "viewer")
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/jpeg"
    sequence = int(response.headers["x-sequence"])
    sent = source.sent["right"][sequence]
    assert response.content == sent.jpeg
    assert response.headers["x-timestamp"] == sent.x_timestamp


def test_video_off_stops_the_frames_and_on_brings_them_back(api: Api, source: CameraSource) -> None:
    with open_ws(api, "viewer", video=True) as (client, _):
        frames_of(client, 1)
        client.send({"type": "video", "enabled": False, "id": "off"})
        assert client.reply("off")["type"] == "ack"
        produced, states = source.sequence("left"), client.states
        late: list[Frame] = []
        deadline = time.monotonic() + VIDEO_OFF_WATCH_S
        while time.monotonic() < deadline:
            with contextlib.suppress(AssertionError):
                message = client.next(timeout=max(0.0, deadline - time.monotonic()))
                if isinstance(message, Frame):
                    late.append(message)
        assert source.sequence("left") > produced + 5, "the cameras did not go on producing"
        assert client.states > states, "the state stopped too"
        assert late == [], f"{len(late)} frames after video off"
        client.send({"type": "video", "enabled": True, "id": "on"})
        assert client.reply("on")["type"] == "ack"
        assert all(frames_of(client, 2).values())


# -- frames acknowledged, frames too old ------------------------------------------------------


def taken(client: WsClient) -> list[Frame]:
    """The frames the client has read so far and not yet handed out (no waiting)."""
    frames = []
    with contextlib.suppress(queue.Empty):
        while True:
            message = client.messages.get_nowait()
            if isinstance(message, Frame):
                frames.append(message)
    return frames


def watch_frames(client: WsClient, seconds: float) -> list[Frame]:
    """Every frame the client reads in the next ``seconds``."""
    frames: list[Frame] = []
    deadline = time.monotonic() + seconds
    while (remaining := deadline - time.monotonic()) > 0:
        with contextlib.suppress(AssertionError):
            message = client.next(timeout=remaining)
            if isinstance(message, Frame):
                frames.append(message)
    return frames


def ask_for_acks(client: WsClient, ident: str = "acks") -> None:
    client.send({"type": "video", "enabled": True, "ack": True, "timings": True, "id": ident})
    reply = client.reply(ident)
    assert reply["type"] == "ack" and reply["detail"] == "video on (ack, timings)", reply


def test_an_acking_client_has_one_frame_per_camera_in_flight(
    api: Api, source: CameraSource, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(video_module, "ACK_TIMEOUT_S", 60.0)
    with open_ws(api, "viewer") as (client, hello):
        assert hello["limits"]["video_max_frame_age_s"] == MAX_FRAME_AGE_S
        ask_for_acks(client)
        first = frames_of(client, 1)
        produced = {name: source.sequence(name) for name in CAMERAS}
        held = watch_frames(client, ACK_WATCH_S)
        assert source.sequence("left") > produced["left"] + 3, "the cameras did not go on"
        assert held == [], f"{len(held)} frames sent while the last was not acknowledged"
        assert [len(first[name]) for name in CAMERAS] == [1, 1], first
        client.send(first["left"][0].ack())
        after = client.wait(lambda m: isinstance(m, Frame))
        # The newest frame, not the one after the acknowledged: nothing queued meanwhile.
        assert after.camera == "left" and after.sequence > produced["left"], after
        assert watch_frames(client, ACK_WATCH_S) == [], "the right camera's is still in flight"
    for frame in (first["left"][0], first["right"][0], after):
        sent = source.sent[frame.camera][frame.sequence]
        assert frame.version == 2 and frame.jpeg == sent.jpeg
        assert frame.served_time is not None and frame.received_time is not None
        # One host, one clock: capture <= served <= received <= relayed (header rounding 1 us).
        times = [frame.capture_time, frame.served_time, frame.received_time, frame.relay_time]
        assert all(b >= a - 1e-6 for a, b in itertools.pairwise(times)), times


def test_a_client_that_stops_acknowledging_holds_back_no_other(
    api: Api, source: CameraSource, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(video_module, "ACK_TIMEOUT_S", 60.0)
    with open_ws(api, "viewer") as (stuck, _), open_ws(api, "op") as (brisk, _):
        ask_for_acks(stuck)
        ask_for_acks(brisk, "brisk")
        frames_of(stuck, 1)  # its one frame per camera, never acknowledged
        got: dict[str, list[Frame]] = {name: [] for name in CAMERAS}

        def acknowledged(message: Any) -> bool:
            if isinstance(message, Frame):
                brisk.send(message.ack())
                got[message.camera].append(message)
            return all(len(frames) >= FRAMES_TO_CHECK for frames in got.values())

        brisk.wait(acknowledged, timeout=10.0)
        late = taken(stuck)
    assert late == [], f"the stuck client got {len(late)} more frames"
    for frames in got.values():
        sequences = [f.sequence for f in frames]
        assert sequences == sorted(set(sequences))


def test_a_frame_never_acknowledged_is_given_up_after_the_timeout(
    api: Api, source: CameraSource, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(video_module, "ACK_TIMEOUT_S", 0.2)
    with open_ws(api, "viewer") as (client, hello):
        assert hello["limits"]["video_ack_timeout_s"] == 0.2
        ask_for_acks(client)
        got = frames_of(client, 3)  # no ack at all: only the timeout lets more come
    for frames in got.values():
        sequences = [f.sequence for f in frames]
        assert sequences == sorted(set(sequences))


def test_frames_older_than_the_age_limit_are_not_relayed(
    api: Api, rig: Rig, source: CameraSource
) -> None:
    streams = rig.backend.streams

    def stale_at_the_backend() -> bool:
        frames = [stream.latest() for stream in streams.values()]
        return all(f is not None and time.time() - f.capture_time > 5.0 for f in frames)

    with open_ws(api, "viewer") as (client, _):
        source.capture_offset_s = STALE_OFFSET_S
        try:
            assert wait_for(stale_at_the_backend, 5.0), "the stale frames did not arrive"
            client.send({"type": "video", "enabled": True, "id": "on"})
            assert client.reply("on")["type"] == "ack"
            received = streams["left"].frames_received
            relayed = watch_frames(client, STALE_WATCH_S)
            stale_received = streams["left"].frames_received - received
            still_stale = stale_at_the_backend()
        finally:
            source.capture_offset_s = 0.0
        assert stale_received >= 5 and still_stale, "too few stale frames to tell"
        assert relayed == [], f"{len(relayed)} frames older than the limit were relayed"
        fresh = frames_of(client, 2)  # fresh frames again: relayed again
    for frames in fresh.values():
        assert all(time.time() - f.capture_time < 5.0 for f in frames)


# -- a slow client, over a real socket ----------------------------------------------------------


@contextlib.contextmanager
def served(api: Api) -> Iterator[int]:
    """The same station behind uvicorn, as `backend.api.server` runs it; the port."""
    config = uvicorn.Config(
        create_app(api.station),
        host="127.0.0.1",
        port=0,
        ws="websockets-sansio",
        ws_per_message_deflate=False,
        log_level="warning",
        access_log=False,
        timeout_graceful_shutdown=2,  # a refused handshake's connection must not hold it
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: server.started, 10.0), "uvicorn did not start"
        yield server.servers[0].sockets[0].getsockname()[1]
    finally:
        server.should_exit = True
        thread.join(timeout=5.0)
        if thread.is_alive():  # still waiting on a connection: end it now
            server.force_exit = True
            thread.join(timeout=5.0)


def kernel_buffer_limit() -> int:
    """The most a sender's TCP send buffer may grow to on this host, bytes."""
    with open("/proc/sys/net/ipv4/tcp_wmem") as f:
        return int(f.read().split()[2])


@contextlib.contextmanager
def large_frames_viewer(
    api: Api, source: CameraSource, rcvbuf: int | None = None, auto_ack: bool = False
) -> Iterator[WsClient]:
    """A viewer over a real socket while the cameras send large frames; ``rcvbuf``: the
    client's kernel receive buffer (default: the system's)."""
    source.pool = source.large
    try:
        with served(api) as port:
            sock = socket.create_connection(("127.0.0.1", port))
            if rcvbuf is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            with ws_connect(
                f"ws://127.0.0.1:{port}{WS_PATH}",
                sock=sock,
                max_size=2**23,
                subprotocols=[SUBPROTOCOL, f"bearer.{TOKENS['viewer'][1]}"],
                max_queue=SLOW_CLIENT_MAX_QUEUE,
            ) as ws:
                yield WsClient(ws.recv, ws.send, ws.send, auto_ack=auto_ack)
    finally:
        source.pool = source.small


def test_a_slow_client_gets_recent_frames_not_a_backlog(api: Api, source: CameraSource) -> None:
    """A page that does not read for a while must find recent frames when it reads again.

    Between the hub's one-frame slots and the page there are only buffers of bounded
    size: uvicorn's write buffer, the server's kernel send buffer (at most tcp_wmem's
    maximum), the client's receive buffer (set small here) and the client library's
    queue. Frames still produced before the pause ended can only be what fits in those;
    a queue in the server would deliver nearly all of those produced during the pause.
    """
    with large_frames_viewer(api, source, rcvbuf=SLOW_CLIENT_RCVBUF) as client:
        frames_of(client, 2)
        client.pause()
        before = {name: source.sequence(name) for name in CAMERAS}
        time.sleep(SLOW_CLIENT_PAUSE_S)
        resumed = {name: source.sequence(name) for name in CAMERAS}
        client.resume()
        stale = {name: 0 for name in CAMERAS}
        fresh = {name: 0 for name in CAMERAS}

        def caught_up(message: Any) -> bool:
            if isinstance(message, Frame):
                late = message.sequence <= resumed[message.camera]
                (stale if late else fresh)[message.camera] += 1
            return all(n >= 2 for n in fresh.values())

        client.wait(caught_up, timeout=20.0)
    produced = sum(resumed[n] - before[n] for n in CAMERAS)
    frame_bytes = min(len(j) for j in source.large)
    buffers = kernel_buffer_limit() + 2 * SLOW_CLIENT_RCVBUF + UVICORN_HIGH_WATER_BYTES
    # What the buffers hold, the client's queue, and per camera three: one on its way
    # from the camera to the hub (produced, so counted, before the pause ended), the
    # slot's, and one in flight to the client.
    bound = buffers // frame_bytes + 1 + SLOW_CLIENT_MAX_QUEUE + 3 * len(CAMERAS)
    assert produced > 2 * bound, "the pause was too short to tell a queue from buffers"
    assert sum(stale.values()) <= bound, (
        f"{sum(stale.values())} stale frames after the pause (of {produced} produced): "
        f"a backlog beyond the {bound} the buffers can hold"
    )


def test_an_acking_client_that_pauses_finds_one_old_frame_per_camera_then_the_newest(
    api: Api, rig: Rig, source: CameraSource, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The page's way over a real socket: it acknowledges each frame as it reads it, so
    whatever the buffers could hold, only the frame in flight per camera waits in them
    while it does not read (and the one it was reading when it stopped). Older means
    older than the newest frame the backend had when the client read again."""
    monkeypatch.setattr(video_module, "ACK_TIMEOUT_S", 60.0)
    with large_frames_viewer(api, source, auto_ack=True) as client:
        client.send({"type": "video", "enabled": False, "id": "off"})
        assert client.reply("off")["type"] == "ack"  # frames sent before it: read
        ask_for_acks(client)
        frames_of(client, 2)
        client.pause()
        before = {name: source.sequence(name) for name in CAMERAS}
        time.sleep(SLOW_CLIENT_PAUSE_S)
        resumed = {name: source.sequence(name) for name in CAMERAS}
        newest = {name: rig.backend.streams[name].latest().sequence for name in CAMERAS}
        client.resume()
        stale = {name: 0 for name in CAMERAS}
        fresh = {name: 0 for name in CAMERAS}

        def caught_up(message: Any) -> bool:
            if isinstance(message, Frame):
                late = message.sequence < newest[message.camera]
                (stale if late else fresh)[message.camera] += 1
            return all(n >= 2 for n in fresh.values())

        client.wait(caught_up, timeout=20.0)
    produced = sum(resumed[n] - before[n] for n in CAMERAS)
    assert produced > 10 * len(CAMERAS), "the pause was too short to tell"
    assert sum(stale.values()) <= len(CAMERAS) + 1, (stale, produced)


def test_a_real_handshake_refusal_carries_the_status(api: Api) -> None:
    with served(api) as port:
        for headers, status in [({}, 401), ({"Origin": "http://evil.example"}, 403)]:
            with pytest.raises(InvalidStatus) as refused:
                ws_connect(
                    f"ws://127.0.0.1:{port}{WS_PATH}",
                    additional_headers=headers,
                    subprotocols=[SUBPROTOCOL, f"bearer.{TOKENS['op'][1]}"]
                    if status == 403
                    else [SUBPROTOCOL],
                    open_timeout=10.0,
                )
            assert refused.value.response.status_code == status
