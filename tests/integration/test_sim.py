"""`uw3hil sim`: one command brings the rig up, Ctrl-C brings it down, a dead child fails it."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import urllib.request

import pytest

from protocol.bus import open_bus
from protocol.client import UW3Client
from protocol.messages import ControllerState
from rig.processes import free_port

pytestmark = pytest.mark.processes
UP = re.compile(r"rig up on .*\(bus pid (\d+), emulator pid (\d+), backend pid (\d+)\)")
PAGE = re.compile(r"page: +(http://\S+)/#token=(\S+)")


class Sim:
    def __init__(self, process: subprocess.Popen, pids: list[int], page: str, token: str) -> None:
        self.process, self.pids, self.page, self.token = process, pids, page, token


def start_sim(channel: str, tmp_path) -> Sim:
    """The rig on ports of its own, with the tokens `uw3hil sim` makes itself."""
    ports = [str(free_port()) for _ in range(3)]
    env = os.environ | {"UW3HIL_BACKEND__API__AUDIT_DB": f'"{tmp_path / "audit.sqlite3"}"'}
    env.pop("UW3HIL_BACKEND__API__TOKENS", None)
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig",
            "-q",
            "sim",
            "-i",
            "remote",
            "-c",
            channel,
            "--api-port",
            ports[0],
            "--video-port",
            ports[1],
            "--harness-port",
            ports[2],
        ],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env=env,
    )
    pids = None
    for line in sim.stdout:
        if match := UP.search(line):
            pids = [int(p) for p in match.groups()]
        if (match := PAGE.search(line)) and pids:
            return Sim(sim, pids, match[1], match[2])
    raise AssertionError(f"sim exited with {sim.wait()} before the rig came up")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped) is not alive either.
    with open(f"/proc/{pid}/stat") as stat:
        return stat.read().split()[2] != "Z"


def get(url: str, token: str | None = None) -> tuple[int, bytes]:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers)) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_sim_starts_the_rig_and_ctrl_c_stops_every_child(tmp_path):
    channel = f"ws://127.0.0.1:{free_port()}/"
    sim = start_sim(channel, tmp_path)
    try:
        bus = open_bus("remote", channel)
        try:
            assert UW3Client(bus).wait_for_state(ControllerState.DISABLED, timeout=5)
        finally:
            bus.shutdown()
        # The printed URL serves the page, and its token is an operator's.
        status, page = get(sim.page + "/")
        assert status == 200 and b"<html" in page.lower()
        assert get(f"{sim.page}/api/v1/state")[0] == 401
        status, body = get(f"{sim.page}/api/v1/state", sim.token)
        assert status == 200 and b'"joints"' in body
        sim.process.send_signal(signal.SIGINT)
        assert sim.process.wait(timeout=15) == 0
        assert not any(alive(pid) for pid in sim.pids)
    finally:
        if sim.process.poll() is None:
            sim.process.kill()


@pytest.mark.parametrize("victim", [1, 2], ids=["emulator", "backend"])
def test_sim_exits_nonzero_when_a_child_dies(tmp_path, victim):
    sim = start_sim(f"ws://127.0.0.1:{free_port()}/", tmp_path)
    try:
        os.kill(sim.pids[victim], signal.SIGKILL)
        assert sim.process.wait(timeout=15) != 0
        assert not any(alive(pid) for pid in sim.pids)
    finally:
        if sim.process.poll() is None:
            sim.process.kill()
