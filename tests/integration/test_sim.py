"""`uw3hil sim`: one command brings the rig up, Ctrl-C brings it down, a dead child fails it."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import pytest

from protocol.bus import open_bus
from protocol.client import UW3Client
from protocol.messages import ControllerState
from rig.processes import free_port

pytestmark = pytest.mark.processes
UP = re.compile(r"rig up on .*\(bus pid (\d+), emulator pid (\d+)\)")


def start_sim(channel: str) -> tuple[subprocess.Popen, int, int]:
    sim = subprocess.Popen(
        [sys.executable, "-m", "rig", "-q", "sim", "-i", "remote", "-c", channel],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    for line in sim.stdout:
        if match := UP.search(line):
            return sim, int(match[1]), int(match[2])
    raise AssertionError(f"sim exited with {sim.wait()} before the rig came up")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped) is not alive either.
    with open(f"/proc/{pid}/stat") as stat:
        return stat.read().split()[2] != "Z"


def test_sim_starts_the_rig_and_ctrl_c_stops_every_child():
    channel = f"ws://127.0.0.1:{free_port()}/"
    sim, bus_pid, emulator_pid = start_sim(channel)
    try:
        bus = open_bus("remote", channel)
        try:
            assert UW3Client(bus).wait_for_state(ControllerState.DISABLED, timeout=5)
        finally:
            bus.shutdown()
        sim.send_signal(signal.SIGINT)
        assert sim.wait(timeout=15) == 0
        assert not alive(bus_pid) and not alive(emulator_pid)
    finally:
        if sim.poll() is None:
            sim.kill()


def test_sim_exits_nonzero_when_a_child_dies():
    sim, bus_pid, emulator_pid = start_sim(f"ws://127.0.0.1:{free_port()}/")
    try:
        os.kill(emulator_pid, signal.SIGKILL)
        assert sim.wait(timeout=15) != 0
        assert not alive(bus_pid)
    finally:
        if sim.poll() is None:
            sim.kill()
