"""Finding 9: the emulator's test harness takes no change from a stranger or a web page:
a token, a JSON body and a sane length, or nothing is changed."""

from __future__ import annotations

import json
import socket

import pytest

from tests.emulator.test_harness import AUTHORIZED, TOKEN, call

FAULT = {"spec": "stuck=3"}


def faults(server) -> list:
    return call(server, "GET", "/faults")[1]


@pytest.mark.parametrize(
    "headers",
    [
        {"Content-Type": "application/json"},  # no token
        {"Content-Type": "application/json", "Authorization": "Bearer wrong-token-0123456789"},
        {"Content-Type": "text/plain", "Authorization": f"Bearer {TOKEN}"},  # a form's type
        {**AUTHORIZED, "Content-Type": "application/x-www-form-urlencoded"},
    ],
    ids=["no-token", "wrong-token", "text-plain", "form"],
)
def test_a_fault_is_only_injected_with_the_token_and_json(server, headers: dict) -> None:
    status, answer = call(server, "POST", "/faults", FAULT, headers=headers)
    assert status in (401, 415), (status, answer)
    assert faults(server) == []
    for path in ("/reset", "/faults"):
        method = "POST" if path == "/reset" else "DELETE"
        assert call(server, method, path, headers={})[0] == 401


@pytest.mark.parametrize("length", ["-1", "abc", "1e3"])
def test_a_length_that_is_not_a_count_is_refused(server, length: str) -> None:
    host, port = server.httpd.server_address[:2]
    body = json.dumps(FAULT).encode() + b"x" * 200_000
    with socket.create_connection((host, port), timeout=5.0) as conn:
        head = (
            f"POST /faults HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n"
            f"Authorization: Bearer {TOKEN}\r\nContent-Length: {length}\r\n\r\n"
        )
        conn.sendall(head.encode() + body[:4096])
        answer = conn.recv(4096)
    assert answer.startswith(b"HTTP/1.0 400") or answer.startswith(b"HTTP/1.1 400"), answer[:80]
    assert faults(server) == []


def test_with_the_token_and_json_it_works_and_reading_stays_open(server) -> None:
    assert call(server, "POST", "/faults", FAULT)[0] == 200
    assert [f["kind"] for f in faults(server)] == ["stuck"]
    assert call(server, "GET", "/truth", headers={})[0] == 200
