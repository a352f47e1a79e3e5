"""Finding 5: the rig survives losing its bus. After the bus server or the emulator is
killed and started again, the backend says so within a second and /health is down; the
nodes reconnect by themselves; the logs grow by a few lines, not a line per cycle; and
nothing moves until the operator enables again. Real processes, the launcher's rig."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path

import can
import httpx
import pytest

from protocol.client import Transmitter
from protocol.e2e import counter_of
from protocol.messages import ControlMode, ControlRequest, Request
from protocol.resilient_bus import BusDown, ResilientBus
from protocol.timing import wait_until
from rig.processes import TOLERANT_SETTINGS, Rig, RigOptions, make_tokens, running_rig

NOTICED_TIMEOUT_S = 10.0  # functional: it is noticed at all (how soon is a figure, not a test)
RECOVERY_TIMEOUT_S = 20.0
LOG_BYTES_PER_S = 2000  # a few lines a second at most, while the link is down
DOWN_FOR_S = 3.0  # the link stays down this long while the logs are watched
NOTHING_MOVES_S = 0.3  # the arm is watched this long after a refused jog
JOG_PERIOD_S = 0.1  # 10 Hz, as the page sends while a key is held
STILL_SPEED_RAD_S = 1e-3


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    tokens = make_tokens(("operator", "operator"))
    options = RigOptions(backend=True, tokens=tokens, workdir=tmp_path, settings=TOLERANT_SETTINGS)
    with running_rig(options) as running:
        yield running


def client(rig: Rig) -> httpx.Client:
    token = rig.tokens["operator"].token
    headers = {"Authorization": f"Bearer {token}"}
    return httpx.Client(base_url=f"{rig.api_url}/api/v1", headers=headers, timeout=10.0)


def wait(predicate, timeout: float, period: float = 0.05) -> float | None:
    """Seconds until ``predicate`` held, or None if it never did within ``timeout``."""
    start = time.monotonic()
    if wait_until(predicate, timeout, period):
        return time.monotonic() - start
    return None


def log_bytes(rig: Rig) -> int:
    assert rig.workdir is not None
    return sum(p.stat().st_size for p in rig.workdir.glob("*.log"))


@pytest.mark.processes
@pytest.mark.parametrize("lost", ["bus", "emulator"])
def test_the_rig_reports_a_lost_bus_recovers_and_waits_for_enable(rig: Rig, lost: str) -> None:
    with client(rig) as api:
        assert api.post("/control/acquire").status_code == 200
        enabled = api.post("/enable", json={})
        assert enabled.status_code == 200, enabled.text
        assert api.get("/health").status_code == 200
        # Jogging when the bus goes: the controller is in velocity mode, watching.
        jog = {"velocities_rad_s": [0.05, 0, 0, 0, 0, 0]}
        for _ in range(5):
            assert api.post("/teleop", json=jog).status_code == 200
            time.sleep(JOG_PERIOD_S)
        before = log_bytes(rig)
        rig.processes[lost].kill()
        rig.processes[lost].wait()
        noticed = wait(lambda: api.get("/health").status_code == 503, NOTICED_TIMEOUT_S)
        assert noticed is not None, "the health check did not report the bus down"
        assert api.get("/health").json()["status"] == "down"
        time.sleep(DOWN_FOR_S)
        grown = log_bytes(rig) - before
        assert grown <= LOG_BYTES_PER_S * (DOWN_FOR_S + 1), f"the logs grew {grown} bytes"
        rig.restart(lost)
        back = wait(lambda: api.get("/state").json()["link"]["status"] == "ok", RECOVERY_TIMEOUT_S)
        assert back is not None, api.get("/state").json()["link"]
        state = api.get("/state").json()
        # Stopped by its watchdog (the bus), or fresh from boot (the emulator); the
        # backend's latched fault stays until Enable either way.
        assert state["controller"]["state"] in ("WATCHDOG", "DISABLED"), state["controller"]
        assert state["fault"] is not None
        truth = rig.truth()
        assert max(map(abs, truth["joint_speeds_rad_s"])) <= STILL_SPEED_RAD_S
        refused = api.post("/teleop", json={"velocities_rad_s": [0.1, 0, 0, 0, 0, 0]})
        assert refused.status_code == 409, refused.text
        time.sleep(NOTHING_MOVES_S)
        assert max(map(abs, rig.truth()["joint_speeds_rad_s"])) <= STILL_SPEED_RAD_S
        enabled = api.post("/enable", json={})  # and Enable recovers it
        assert enabled.status_code == 200, enabled.text
        assert wait(lambda: api.get("/health").status_code == 200, 5.0) is not None


class FlakyBus(can.BusABC):
    """A bus whose link can be broken and mended, and that keeps what was sent."""

    def __init__(self) -> None:
        self.broken = False
        self.sent: list[can.Message] = []
        super().__init__(channel="flaky")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.broken:
            raise OSError("broken pipe")
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None):
        if self.broken:
            raise OSError("connection reset")
        return None, True


def test_a_frame_that_was_not_sent_gives_its_counter_back() -> None:
    """Else the controller sees a jump for a request it never had, and refuses the next
    ones as out of sequence (Enable after a bus loss once failed so)."""
    bus = FlakyBus()
    tx = Transmitter(bus)
    tx.send(ControlRequest(Request.RESET, ControlMode.VELOCITY))
    bus.broken = True
    for _ in range(5):
        with pytest.raises(OSError):
            tx.send(ControlRequest(Request.ENABLE, ControlMode.VELOCITY))
    bus.broken = False
    tx.send(ControlRequest(Request.ENABLE, ControlMode.VELOCITY))
    counters = [counter_of(m.data) for m in bus.sent]
    assert counters == [0, 1]


def test_a_resilient_bus_reconnects_and_says_so_a_few_times(caplog) -> None:
    links: list[FlakyBus] = []
    failing = {"opens": 0}

    def opener() -> FlakyBus:
        if failing["opens"] > 0:
            failing["opens"] -= 1
            raise OSError("connection refused")
        links.append(FlakyBus())
        return links[-1]

    bus = ResilientBus(opener, "test link")
    links[0].broken = True
    failing["opens"] = 3
    with caplog.at_level(logging.WARNING, logger="uw3hil.bus"):
        assert bus.recv(0.0) is None  # the loss: no exception
        with pytest.raises(BusDown):
            bus.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
        deadline = time.monotonic() + 10.0
        while len(links) < 2 and time.monotonic() < deadline:
            bus.recv(0.05)
    assert len(links) == 2 and bus.up and bus.losses == 1
    bus.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
    assert len(links[1].sent) == 1
    assert len(caplog.records) <= 3, [r.getMessage() for r in caplog.records]
    bus.shutdown()
