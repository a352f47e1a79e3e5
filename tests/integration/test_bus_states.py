"""The rig's bus going error-passive and bus-off, across real processes: the bus server
fails on purpose (rig/bus_faults.py), the backend reports it in its state and stops the
arm, the emulator's truth shows the arm at rest, and nothing moves again until the
operator enables, which is refused while the bus is still off."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from protocol.timing import wait_until
from rig import bus_faults
from rig.processes import TOLERANT_SETTINGS, Rig, RigOptions, make_tokens, running_rig

pytestmark = pytest.mark.processes

SEEN_TIMEOUT_S = 10.0  # functional: it is seen at all (how soon is not this test's)
STILL_RAD_S = 1e-6  # the truth's stop ramp ends at an exact zero
MOVING_RAD_S = 0.02
JOG = {"velocities_rad_s": [0.1, 0, 0, 0, 0, 0]}
BUS_OFF_S = 4.0
PASSIVE_S = 2.0  # its counter (128) is read while it lasts


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> Iterator[Rig]:
    workdir: Path = tmp_path_factory.mktemp("bus-states")
    options = RigOptions(
        backend=True,
        tokens=make_tokens(("operator", "operator")),
        workdir=workdir,
        settings=TOLERANT_SETTINGS,
    )
    with running_rig(options) as running:
        yield running


@pytest.fixture
def api(rig: Rig) -> Iterator[httpx.Client]:
    headers = {"Authorization": f"Bearer {rig.tokens['operator'].token}"}
    with httpx.Client(base_url=f"{rig.api_url}/api/v1", headers=headers, timeout=10.0) as c:
        assert c.post("/control/acquire").status_code == 200
        yield c


def speed(rig: Rig) -> float:
    return max(map(abs, rig.truth()["joint_speeds_rad_s"]))


def until(predicate, timeout: float = SEEN_TIMEOUT_S) -> bool:
    return wait_until(predicate, timeout, 0.05)


def enable_and_jog(rig: Rig, api: httpx.Client) -> None:
    assert until(lambda: api.post("/enable", json={}).status_code == 200)
    assert until(lambda: api.get("/state").json()["fault"] is None)
    assert until(
        lambda: api.post("/teleop", json=JOG).status_code == 200 and speed(rig) > MOVING_RAD_S
    )


def keep_jogging(api: httpx.Client, seconds: float) -> list[int]:
    """The operator keeps pushing the jog (as a held key does); the answers' codes."""
    codes, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        codes.append(api.post("/teleop", json=JOG).status_code)
        time.sleep(0.1)
    return codes


def test_bus_off_is_reported_stops_the_arm_and_waits_for_enable(rig: Rig, api: httpx.Client):
    enable_and_jog(rig, api)
    bus_faults.inject("bus-off", BUS_OFF_S, rig.channel)
    assert until(lambda: api.get("/state").json()["fault_code"] == "bus_off")
    state = api.get("/state").json()
    assert state["link"]["bus_state"] == "BUS-OFF" and state["link"]["status"] == "down"
    assert state["link"]["error_frames"] >= 3  # warning, passive, bus-off
    assert "bus-off" in state["fault"] and "watchdog" in state["fault"]
    assert "BUS-OFF" in state["hint"]
    codes = keep_jogging(api, 0.5)
    # No frame goes: the controller's own watchdog stops the arm (the emulator's truth).
    assert until(lambda: speed(rig) <= STILL_RAD_S)
    assert set(codes) <= {409, 503}, codes
    refused = api.post("/enable", json={})
    assert refused.status_code == 503 and "BUS-OFF" in refused.json()["detail"], refused.text
    # The bus restarts: error-active again, feedback back, and still nothing moves.
    assert until(lambda: api.get("/state").json()["link"]["status"] == "ok", BUS_OFF_S + 10)
    state = api.get("/state").json()
    assert state["link"]["bus_state"] == "ERROR-ACTIVE"
    assert state["fault_code"] == "bus_off" and "press Enable" in state["hint"]
    assert rig.truth()["controller_state"] == "WATCHDOG"
    assert set(keep_jogging(api, 0.5)) == {409}
    assert speed(rig) <= STILL_RAD_S
    # Enable brings it back.
    enable_and_jog(rig, api)
    api.post("/stop", json={})


def test_error_passive_is_reported_and_stops_the_arm_until_enable(rig: Rig, api: httpx.Client):
    enable_and_jog(rig, api)
    before = api.get("/state").json()["link"]["error_frames"]
    bus_faults.inject("error-passive", PASSIVE_S, rig.channel)
    assert until(lambda: api.get("/state").json()["fault_code"] == "bus_error_passive")
    state = api.get("/state").json()
    assert "error-passive" in state["fault"] and state["link"]["error_frames"] > before
    assert state["link"]["tx_errors"] == 128
    # Frames pass: the backend's stop reaches the controller, which holds, enabled.
    assert until(lambda: speed(rig) <= STILL_RAD_S)
    assert set(keep_jogging(api, 0.5)) == {409}
    assert rig.truth()["controller_state"] == "ENABLED"
    assert until(lambda: api.get("/state").json()["link"]["bus_state"] == "ERROR-ACTIVE")
    assert api.get("/state").json()["fault_code"] == "bus_error_passive"  # still latched
    assert speed(rig) <= STILL_RAD_S
    enable_and_jog(rig, api)
    api.post("/stop", json={})
