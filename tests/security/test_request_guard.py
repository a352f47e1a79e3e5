"""Findings 4 and 9's API half: a request is judged from its headers before anything
reads its body. Over a real uvicorn server and raw sockets, because what matters is what
the server does before a body has arrived (a test client hands the app whole bodies)."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections.abc import Iterator

import pytest
import uvicorn

from backend.api.app import create_app
from tests.backend.api.conftest import TOKENS, Api, wait_for

ANSWER_TIMEOUT_S = 5.0  # an answer comes at once; without the guard it never comes
NOTHING_MOVES_S = 0.3  # the arm is watched this long after a refused request
ROOM_AGAIN_S = 1.0  # the unauthenticated rows are bounded per second: room for one again


@pytest.fixture
def served(api: Api) -> Iterator[tuple[Api, int]]:
    """The station of ``api`` behind a real uvicorn on a free loopback port."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(create_app(api.station), log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    assert wait_for(lambda: server.started, 10.0), "uvicorn did not start"
    try:
        yield api, port
    finally:
        server.should_exit = True
        thread.join(10.0)
        sock.close()


def exchange(port: int, head: str, body: bytes = b"") -> tuple[int, dict]:
    """Send a request's head (and maybe part of a body), then read the answer: its
    status and JSON (or its text, as ``{"text": ...}``). The connection stays open, as a
    slow attacker's would."""
    with socket.create_connection(("127.0.0.1", port), timeout=ANSWER_TIMEOUT_S) as conn:
        conn.sendall(head.replace("\n", "\r\n").encode() + b"\r\n" + body)
        data = b""
        with contextlib.suppress(TimeoutError):
            while b"\r\n\r\n" not in data or not _complete(data):
                chunk = conn.recv(65536)
                if not chunk:
                    break
                data += chunk
    assert data, "no answer before the body was sent"
    status = int(data.split(b" ", 2)[1])
    head, _, body_text = data.partition(b"\r\n\r\n")
    # The HTTP parser itself refuses some requests, with a plain-text answer.
    is_json = b"application/json" in head.lower()
    return status, json.loads(body_text) if is_json else {"text": body_text.decode()}


def _complete(data: bytes) -> bool:
    head, _, rest = data.partition(b"\r\n\r\n")
    for line in head.split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return len(rest) >= int(line.split(b":")[1])
    return True


def head(path: str, length: int | str, token: str | None = None, media: str = "application/json"):
    lines = [f"POST /api/v1{path} HTTP/1.1", "Host: 127.0.0.1", f"Content-Type: {media}"]
    lines.append(f"Content-Length: {length}")
    if token:
        lines.append(f"Authorization: Bearer {token}")
    return "\n".join(lines) + "\n"


OPERATOR = TOKENS["op"][1]


def test_an_announced_large_body_is_refused_before_it_is_sent(served) -> None:
    _, port = served
    status, answer = exchange(port, head("/teleop", 30 * 1024 * 1024, OPERATOR))
    assert status == 413 and answer["error"] == "too_large"
    assert "65536" in answer["detail"]


def test_no_token_is_refused_before_the_body_is_sent(served) -> None:
    api, port = served
    before = len(api.station.audit)
    status, answer = exchange(port, head("/teleop", 1000))
    assert status == 401 and answer["error"] == "unauthorized"
    assert len(api.station.audit) == before + 1  # audited, at the bounded rate


@pytest.mark.parametrize("length", ["-1", "1e3", "12 34", "0x10"])
def test_a_length_that_is_not_a_count_is_refused(served, length: str) -> None:
    _, port = served
    status, _ = exchange(port, head("/teleop", length, OPERATOR), b"{}")
    assert status == 400


def test_a_streamed_body_over_the_limit_is_cut_off(served) -> None:
    _, port = served
    lines = ["POST /api/v1/teleop HTTP/1.1", "Host: 127.0.0.1", "Content-Type: application/json"]
    lines += ["Transfer-Encoding: chunked", f"Authorization: Bearer {OPERATOR}"]
    chunk = b"x" * 32768
    body = (f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n") * 3  # 96 KiB, never ended
    status, answer = exchange(port, "\n".join(lines) + "\n", body)
    assert status == 413 and answer["error"] == "too_large"


@pytest.mark.parametrize("media", ["text/plain", "application/x-www-form-urlencoded"])
def test_a_body_that_is_not_json_is_refused_and_nothing_moves(api: Api, media: str) -> None:
    api.ready("op", "teleop")
    body = json.dumps({"velocities_rad_s": [0.1, 0, 0, 0, 0, 0]})
    with api.rig.watch() as watch:
        response = api.post("/teleop", "op", content=body, headers={"Content-Type": media})
        time.sleep(NOTHING_MOVES_S)
    assert response.status_code == 415, response.text
    assert "application/json" in response.json()["detail"]
    watch.assert_still()


def test_unauthenticated_attempts_are_audited_at_a_bounded_rate(api: Api) -> None:
    before = len(api.station.audit)
    for _ in range(300):
        assert api.post("/teleop", None, json={"velocities_rad_s": [0] * 6}).status_code == 401
    written = len(api.station.audit) - before
    # A burst's worth is written one by one; the rest is summed up, not lost.
    assert 1 <= written <= 20, written
    api.post("/teleop", None, json={})  # sums up what was not written (once there is room)
    time.sleep(ROOM_AGAIN_S)
    api.post("/teleop", None, json={})
    newest = api.station.audit.recent(1)[0]
    assert "more unauthenticated attempts" in newest["detail"], newest
