"""The loop's IPC in one process: a real `Backend` behind a `LoopServer` on a Unix socket,
a `LoopClient` (and a `Station` on it) connected to it, an `EmulatorNode` on the same
virtual CAN channel as the oracle of what the arm really does."""

from __future__ import annotations

import itertools
import os
import secrets
import time
from collections.abc import Iterator
from dataclasses import dataclass
from multiprocessing import AuthenticationError
from multiprocessing.connection import Client
from pathlib import Path

import can
import numpy as np
import pytest

from backend.api.audit import AuditLog
from backend.api.security import TokenStore
from backend.api.station import Station
from backend.app import Backend
from backend.config import LoopConfig
from backend.control.faults import FaultCode
from backend.control.supervisor import Activity, Event, EventKind, Mode
from backend.errors import NotReady, WrongMode
from backend.loop.client import LoopClient
from backend.loop.messages import LoopGone
from backend.loop.server import LoopServer, new_events
from emulator.node import EmulatorNode
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.messages import ControllerState
from tests.backend.api.conftest import TOLERANT_EMULATOR, api_config, backend_config, wait_for

_channels = itertools.count()
LOOP = LoopConfig(loop_timeout_s=0.5, station_timeout_s=0.5, stop_confirm_timeout_s=0.1)
HUNG_S = 0.5  # a patched loop operation takes this long: past stop_confirm_timeout_s


@dataclass
class IpcRig:
    node: EmulatorNode
    backend: Backend
    server: LoopServer
    client: LoopClient
    buses: list[can.BusABC]

    def truth_state(self) -> ControllerState:
        with self.node.lock:
            return self.node.controller.state

    def truth_q(self) -> np.ndarray:
        with self.node.lock:
            return self.node.plant.q.copy()

    def close(self) -> None:
        self.client.close()
        self.server.close()
        self.backend.close()
        self.node.stop()
        for bus in self.buses:
            bus.shutdown()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[IpcRig]:
    channel = f"ipc-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    config = backend_config(loop=LOOP)
    cameras = load_section("cameras", Cameras)
    node = EmulatorNode(buses[0], TOLERANT_EMULATOR, rng=np.random.default_rng(3))
    backend = Backend(buses[1], config, cameras)
    address, key = str(tmp_path / "loop.sock"), secrets.token_bytes(32)
    server = LoopServer(backend, address, key, config.loop)
    client = LoopClient(address, key, config, buses[2], cameras)
    rig = IpcRig(node, backend, server, client, buses)
    node.start()
    backend.start(streams=False)
    server.start()
    client.start(streams=False)
    try:
        assert wait_for(lambda: client.alive and _booted(client), 5.0), client.view().health
        yield rig
    finally:
        rig.close()


def _booted(client: LoopClient) -> bool:
    state = client.state
    return (
        state is not None
        and state.status is not None
        and state.valid
        and (state.status.state != ControllerState.BOOT)
    )


def test_snapshots_carry_the_loops_state(rig: IpcRig) -> None:
    view = rig.client.view()
    assert view.loop_health() == ("running", None)
    assert view.snapshot.pid == os.getpid()
    # The joint positions the station sees are the emulator's (to within a few cycles).
    assert np.max(np.abs(view.state.q - rig.truth_q())) < 1e-3
    assert view.supervisor.mode == Mode.TELEOP
    assert view.runner.stats.cycles > 0 and view.runner.stats.samples()


def test_commands_take_effect_and_refusals_come_back_as_domain_errors(rig: IpcRig) -> None:
    client = rig.client
    assert client.enable()
    assert rig.truth_state() == ControllerState.ENABLED
    client.set_mode(Mode.ASSIST)
    assert rig.backend.supervisor.mode == Mode.ASSIST
    with pytest.raises(WrongMode, match="tele-operation needs mode 'teleop'"):
        client.teleop((0.1, 0, 0, 0, 0, 0))
    with pytest.raises(NotReady, match="no pending plan"):
        client.go()
    with pytest.raises(ValueError, match="exceeds its limit"):
        client.teleop((100.0, 0, 0, 0, 0, 0))
    client.set_mode(Mode.TELEOP)
    client.teleop((0.05, 0, 0, 0, 0, 0))
    assert wait_for(lambda: client.activity == Activity.TELEOP, 1.0)
    assert rig.backend.supervisor.activity == Activity.TELEOP


def test_what_a_command_changed_is_in_the_view_when_it_returns(rig: IpcRig) -> None:
    """A plan is checked against the mode the station sees: a mode switch must show there
    before the call returns, not one snapshot later."""
    client = rig.client
    for _ in range(20):
        for mode in (Mode.ASSIST, Mode.TELEOP):
            client.set_mode(mode)
            assert client.supervisor.mode == mode
        client.set_tool_possession(True)
        assert client.supervisor.holding_tool
        client.set_tool_possession(False)
        assert not client.supervisor.holding_tool


def test_events_reach_the_station_once_each(rig: IpcRig) -> None:
    client = rig.client
    client.set_tool_possession(True)
    client.set_tool_possession(False)
    expected = [e.text for e in rig.backend.supervisor.events]

    def loops_events() -> list[str]:  # the station adds its own, of kind "loop"
        return [e.text for e in client.supervisor.events if e.kind != "loop"]

    assert wait_for(lambda: loops_events() == expected, 1.0), (loops_events(), expected)
    texts = loops_events()
    assert texts.count("holding the tool") == 1


def test_new_events_follow_a_bounded_list() -> None:
    a, b, c, d = (Event(0.0, EventKind.SWITCH, f"event {n}", n) for n in range(1, 5))
    assert new_events([a, b, c], None) == ((a, b, c), True)
    assert new_events([a, b, c], 2) == ((c,), False)
    assert new_events([a, b, c], 3) == ((), False)
    assert new_events([b, c], 1) == ((b, c), False)  # a went, but nothing unseen with it
    assert new_events([c, d], 1) == ((c, d), True)  # b was pushed out unseen: start over
    assert new_events([], 0) == ((), False)


def test_the_station_serialises_a_snapshot_as_it_does_the_live_backend(
    rig: IpcRig, tmp_path: Path
) -> None:
    config = api_config(tmp_path)
    audit = AuditLog(config.audit_db)
    try:
        remote = Station(rig.client, config, TokenStore.from_config(config), audit)
        local = Station(rig.backend, config, TokenStore.from_config(config), audit)
        a, b = remote.state(), local.state()
    finally:
        audit.close()
    assert set(a) == set(b)
    for key in ("mode", "activity", "holding_tool", "fault", "pending_plan", "hint"):
        assert a[key] == b[key], key
    assert a["loop"]["status"] == b["loop"]["status"] == "running"
    for ja, jb in zip(a["joints"], b["joints"], strict=True):
        assert abs(ja["position_rad"] - jb["position_rad"]) < 1e-3


def test_a_dead_loop_is_noticed_and_a_stop_becomes_an_estop_on_the_bus(rig: IpcRig) -> None:
    client = rig.client
    assert client.enable()
    rig.server.close()  # the loop's end of the socket closes, as when its process dies
    assert wait_for(lambda: not client.alive, 0.5)
    status, why = client.loop_health()
    assert status == "gone" and "closed" in why
    assert client.view().fault.code == FaultCode.LOOP_GONE
    assert client.view().fault.code == FaultCode.LOOP_GONE
    with pytest.raises(LoopGone):
        client.set_mode(Mode.ASSIST)
    assert rig.truth_state() == ControllerState.ENABLED
    # The loop in this process still runs; only the station's own e-stop can latch this.
    rig.backend.runner.stop()
    loop_thread = rig.backend._thread
    assert wait_for(lambda: not loop_thread.is_alive(), 10.0), "the loop thread did not end"
    assert client.stop("test") is not None
    assert wait_for(lambda: rig.truth_state() == ControllerState.ESTOP, 1.0)


def test_a_stop_the_loop_does_not_confirm_in_time_escalates(rig: IpcRig, monkeypatch) -> None:
    client = rig.client
    assert client.enable()
    monkeypatch.setattr(rig.server.operations, "op_stop", lambda reason: time.sleep(HUNG_S))
    detail = client.stop("stop by test")
    assert detail is not None and "did not answer stop" in detail
    assert wait_for(lambda: rig.truth_state() == ControllerState.ESTOP, 1.0)
    assert any("e-stop sent on the bus" in e.text for e in client.supervisor.events)


def test_an_estop_goes_on_the_bus_from_the_station(rig: IpcRig, monkeypatch) -> None:
    client = rig.client
    assert client.enable()
    monkeypatch.setattr(rig.server.operations, "op_estop", lambda: time.sleep(HUNG_S))
    client.estop()  # the loop never acts on it here: the station's frame does it
    assert wait_for(lambda: rig.truth_state() == ControllerState.ESTOP, 1.0)


def test_a_gone_station_stops_the_motion(rig: IpcRig) -> None:
    client = rig.client
    assert client.enable()
    client.teleop((0.05, 0, 0, 0, 0, 0))
    assert rig.backend.activity == Activity.TELEOP
    client.close()
    assert wait_for(lambda: rig.backend.activity == Activity.HOLD, 1.0)
    texts = [e.text for e in rig.backend.supervisor.events]
    assert any(t.startswith("the operator station is gone") for t in texts), texts


def test_a_command_past_its_expiry_is_refused_but_a_stop_is_obeyed(rig: IpcRig) -> None:
    """What a hung loop finds when it wakes: the station gave up on these long ago."""
    rig.client.close()  # the raw connection below takes the station's place
    conn = Client(rig.server.address, family="AF_UNIX", authkey=rig.client._authkey)
    try:
        late = time.monotonic() - 1.0
        conn.send(("call", 1, "set_mode", ("assist",), late))
        conn.send(("call", 2, "stop", ("late stop",), late))
        replies = {}
        while len(replies) < 2:
            message = conn.recv()
            if message[0] == "reply":
                replies[message[1]] = message
    finally:
        conn.close()
    assert replies[1][2:4] == ("error", "NotReady"), replies[1]
    assert rig.backend.supervisor.mode == Mode.TELEOP
    assert replies[2][2] == "ok"
    assert any(e.text.startswith("late stop") for e in rig.backend.supervisor.events)


def test_a_wrong_key_is_refused_and_the_loop_still_serves_its_station(rig: IpcRig) -> None:
    with pytest.raises(AuthenticationError):
        Client(rig.server.address, family="AF_UNIX", authkey=b"not the key")
    connections = rig.server.connections
    rig.client.close()
    again = LoopClient(
        rig.server.address, rig.client._authkey, rig.client.config, rig.buses[2], None
    )
    again.start(streams=False)
    try:
        assert wait_for(lambda: again.alive, 2.0), again.view().health
        assert rig.server.connections == connections + 1
    finally:
        again.close()
