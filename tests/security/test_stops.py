"""Finding 1: a stop or an e-stop acts whatever its body, its content type or its size,
over REST and over the WebSocket, from a viewer and from an operator without the lock."""

from __future__ import annotations

import json

import pytest

from protocol.messages import ControllerState
from tests.backend.api.conftest import (
    Api,
    assert_stopped_for_good,
    start_assisted_motion,
    wait_for,
)

MEGABYTE = 1 << 20

# (name, body bytes, content type); None: no Content-Type header at all
BODIES = [
    ("a reason", b'{"reason": "collision ahead"}', "application/json"),
    ("an array", b"[]", "application/json"),
    ("plain text", b"stop it", "text/plain"),
    ("a form", b"reason=collision", "application/x-www-form-urlencoded"),
    ("not JSON", b"{", "application/json"),
    ("not UTF-8", b"\xff\xfe", "application/json"),
    ("no type", b'{"a": 1}', None),
    ("one megabyte", b"x" * MEGABYTE, "application/octet-stream"),
]
CALLERS = ["viewer", "op2"]  # op holds the lock and drives; neither of these does
# Stopping a real motion: the gravest bodies from each caller. Every body is also checked
# to be taken as a stop (answered, audited) without a motion, which is quicker.
REST_STOPS = [(who, *b) for who in CALLERS for b in (BODIES[0], BODIES[2], BODIES[-1])]


def _post(api: Api, path: str, who: str, body: bytes, media: str | None):
    headers = {"Content-Type": media} if media else {}
    return api.post(path, who, content=body, headers=headers)


# (path, who, body name, body, type): the stops of a real motion
MOTION_STOPS = [("/stop", *s) for s in REST_STOPS] + [
    ("/estop", "viewer", *BODIES[2]),
    ("/estop", "op2", *BODIES[1]),
    ("/estop", "viewer", *BODIES[-1]),
]


@pytest.mark.parametrize(
    ("path", "who", "name", "body", "media"),
    MOTION_STOPS,
    ids=[f"{s[0][1:]}-{s[1]}-{s[2]}" for s in MOTION_STOPS],
)
def test_a_rest_stop_with_any_body_stops_the_assisted_motion(
    api: Api, path: str, who: str, name: str, body: bytes, media: str | None
) -> None:
    start_assisted_motion(api)
    response = _post(api, path, who, body, media)
    assert response.status_code == 200, response.text
    if path == "/estop":
        assert wait_for(lambda: api.rig.controller_state() == ControllerState.ESTOP, 3.0)
    assert_stopped_for_good(api)


@pytest.mark.parametrize(("name", "body", "media"), BODIES, ids=[b[0] for b in BODIES])
def test_every_body_is_taken_as_a_stop(api: Api, name: str, body: bytes, media: str | None) -> None:
    for path, command in (("/stop", "stop"), ("/estop", "estop")):
        response = _post(api, path, "viewer", body, media)
        assert response.status_code == 200, (path, response.text)
        newest = api.audit(limit=1)[0]
        assert (newest["command"], newest["result"]) == (command, "ok"), newest


def _ws(api: Api, who: str):
    token = api.tokens[who][1]
    return api.client.websocket_connect("/api/v1/ws", subprotocols=["uw3hil.v1", f"bearer.{token}"])


@pytest.mark.parametrize("who", CALLERS)
@pytest.mark.parametrize("kind", ["stop", "estop"])
def test_a_websocket_stop_with_extra_fields_stops_the_assisted_motion(
    api: Api, who: str, kind: str
) -> None:
    start_assisted_motion(api)
    with _ws(api, who) as ws:
        ws.send_text(json.dumps({"type": kind, "id": 7, "reason": "collision", "x": [[]]}))
        answer = _first_answer(ws, 7)
    assert answer["type"] == "ack", answer
    if kind == "estop":
        assert wait_for(lambda: api.rig.controller_state() == ControllerState.ESTOP, 3.0)
    assert_stopped_for_good(api)


@pytest.mark.parametrize("kind", ["stop", "estop"])
def test_a_websocket_stop_over_the_message_size_limit_still_stops(api: Api, kind: str) -> None:
    """Over `ws_max_message_bytes` (4 KiB) other messages are refused; a stop is obeyed."""
    start_assisted_motion(api)
    with _ws(api, "viewer") as ws:
        ws.send_text(json.dumps({"type": kind, "id": 8, "note": "x" * 20_000}))
        answer = _first_answer(ws, 8)
    assert answer["type"] == "ack", answer
    assert_stopped_for_good(api)


def _first_answer(ws, ident: int) -> dict:
    """The ack or error of message ``ident``, skipping pushed state."""
    for _ in range(200):
        message = ws.receive()
        if "text" not in message or message["text"] is None:
            continue
        data = json.loads(message["text"])
        if data.get("id") == ident and data.get("type") in ("ack", "error"):
            return data
    raise AssertionError(f"no answer to message {ident}")
