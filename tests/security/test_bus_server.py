"""Finding 3: a stranger cannot join the rig's CAN bus. The bus server (its own process)
admits only clients that bring the bus token, serves nothing else, and will not listen
beyond loopback unless told to on purpose, with a token of the user's own."""

from __future__ import annotations

import http.client
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from protocol import bus_token
from protocol.bus import open_bus
from protocol.errors import BusUnavailable
from rig.processes import free_port, spawn, stop_all, wait_for_bus

pytestmark = pytest.mark.processes

JOINED_WITHIN_S = 2.0


@pytest.fixture(scope="module")
def server() -> Iterator[tuple[str, int]]:
    port = free_port()
    bus_token.ensure_token()
    process = spawn("bus", "--port", str(port), quiet=True)
    channel = f"ws://127.0.0.1:{port}/"
    try:
        wait_for_bus("remote", channel, [process], timeout=30.0)
        yield channel, port
    finally:
        stop_all([process])


@pytest.mark.parametrize("path", ["/", "/not-the-token-0123456789", "/..%2f"])
def test_a_client_without_the_token_is_refused(server: tuple[str, int], path: str) -> None:
    """As a driver written from the protocol's README would connect: python-can's remote
    interface, straight at the server."""
    _, port = server
    with pytest.raises(AssertionError, match="status"):
        can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}{path}")


def test_the_rigs_own_clients_join_and_hear_each_other(server: tuple[str, int]) -> None:
    channel, _ = server
    with open_bus("remote", channel) as a, open_bus("remote", channel) as b:
        a.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
        heard = b.recv(JOINED_WITHIN_S)
    assert heard is not None and heard.arbitration_id == 0x7FF


def test_a_refusal_says_what_is_missing(server: tuple[str, int], monkeypatch) -> None:
    channel, _ = server
    monkeypatch.setenv(bus_token.TOKEN_ENV, "a-wrong-token-0123456789")
    with pytest.raises(BusUnavailable, match=bus_token.TOKEN_ENV):
        open_bus("remote", channel)


@pytest.mark.parametrize("path", ["/", "/index.html", "/" + "x" * 30])
def test_nothing_but_can_clients_is_served(server: tuple[str, int], path: str) -> None:
    _, port = server
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=5.0)
    connection.request("GET", path)
    assert connection.getresponse().status == 404


def _bus(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if k != bus_token.TOKEN_ENV}
    return subprocess.run(
        [sys.executable, "-m", "rig", "bus", "--port", str(free_port()), *args],
        env=environment | (env or {}),
        capture_output=True,
        text=True,
        timeout=60.0,
    )


def test_a_network_address_is_refused_by_default() -> None:
    done = _bus("--host", "0.0.0.0")
    assert done.returncode == 2
    assert "--allow-remote" in done.stderr


def test_a_network_address_needs_a_token_given_on_purpose(tmp_path: Path) -> None:
    """The generated token file of loopback use is not enough for the network."""
    done = _bus("--host", "0.0.0.0", "--allow-remote")
    assert done.returncode == 2
    assert bus_token.TOKEN_ENV in done.stderr


def test_a_short_token_is_refused() -> None:
    done = _bus("--host", "0.0.0.0", "--allow-remote", env={bus_token.TOKEN_ENV: "short"})
    assert done.returncode == 2
    assert "at least" in done.stderr


def test_the_token_file_is_private(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    monkeypatch.delenv(bus_token.TOKEN_ENV, raising=False)
    token = bus_token.ensure_token()
    path = bus_token.token_file()
    assert path.is_relative_to(tmp_path)
    assert path.stat().st_mode & 0o777 == 0o600
    assert path.parent.stat().st_mode & 0o777 == 0o700
    assert bus_token.ensure_token() == token  # made once, then read
    assert bus_token.with_token("ws://127.0.0.1:1/", token) == f"ws://127.0.0.1:1/{token}"
