"""The fault cases of the bus itself: the loopback bus server going bus-off or
error-passive during a jog (rig/bus_faults.py), as a real SocketCAN interface shows it.

Bus-off: no frame passes, so the backend cannot stop the arm; the controller's watchdog
must, within its timeout and ramp. Error-passive: frames still pass, and the backend
stops the arm on the controller's HOLD ramp. Either way the backend latches its fault,
the arm stays at rest after the bus is back, and only Enable resumes (refused while the
bus is still off).
"""

from __future__ import annotations

import time

from backend.control.faults import FaultCode

from .. import bus_faults
from .cases import EMULATOR, OBSERVE_S, WATCHDOG_BUDGET_MS, Case, Result, judge, with_detail
from .cases_backend import LOOP_MS, fault_after, fault_events, require_no_fault_before
from .drive import jog
from .rig import Api, FaultRig, TruthRecorder

BUS_OFF_S = 2.0
PASSIVE_S = 1.0
RECOVERY_S = 10.0


def _after_the_bus_is_back(api: Api, timeout: float = RECOVERY_S) -> dict:
    deadline = time.monotonic() + timeout
    state = api.state()
    while time.monotonic() < deadline:
        state = api.state()
        if state["link"]["status"] == "ok" and state["link"]["bus_state"] == "ERROR-ACTIVE":
            break
        time.sleep(0.05)
    return state


def _bus_case(rig: FaultRig, kind: str, seconds: float, code: FaultCode) -> Result:
    api, truth = rig.api(), TruthRecorder(rig.harness)
    with truth:
        teleop = jog(rig, truth, api)
        try:
            sent = time.monotonic()
            bus_faults.inject(kind, seconds, rig.rig.channel)
            t0 = rig.harness.emulator_time(sent)
            time.sleep(min(seconds, 0.5))
            refused = api.call("POST", "/enable", {}) if kind == "bus-off" else None
            time.sleep(max(0.0, seconds - 0.5))
            back = _after_the_bus_is_back(api)
            time.sleep(OBSERVE_S)  # the jog goes on pushing: nothing may move
        finally:
            teleop.stop()
        events = fault_events(rig, api)
        require_no_fault_before(rig, events, t0, since=t0 - 2.0)
        found = fault_after(rig, api, t0, events)
        checks = {
            f"{code.value} latched": found is not None and found.code == code.value,
            "still latched after the bus is back": back["fault_code"] == code.value,
            "the bus shown back": back["link"]["bus_state"] == "ERROR-ACTIVE",
        }
        if refused is not None:
            checks["Enable refused while bus-off"] = refused.status_code == 503
            checks["the controller's watchdog latched"] = truth.latest().state == "WATCHDOG"
        budget = WATCHDOG_BUDGET_MS if kind == "bus-off" else LOOP_MS + _ramp_ms()
        result = judge(truth, t0, budget, None, checks)
    resumed = api.call("POST", "/enable", {})
    api.close()
    when = "never" if found is None else f"{(found.time_s - t0) * 1000:.0f} ms"
    return with_detail(
        result,
        f"fault after {when}; {back['link']['error_frames']} error frames seen",
        "" if resumed.status_code < 300 else f"Enable after it: {resumed.status_code}",
    )


def _ramp_ms() -> float:
    return EMULATOR.stop_ramp_s * 1000


def bus_off(rig: FaultRig) -> Result:
    return _bus_case(rig, "bus-off", BUS_OFF_S, FaultCode.BUS_OFF)


def error_passive(rig: FaultRig) -> Result:
    return _bus_case(rig, "error-passive", PASSIVE_S, FaultCode.BUS_ERROR_PASSIVE)


BUS_CASES = [
    Case(
        "bus-off",
        f"the bus server bus-off for {BUS_OFF_S:g} s during a jog (every frame dropped)",
        f"controller watchdog stops the arm within {WATCHDOG_BUDGET_MS:.0f} ms; backend"
        " latches bus_off, refuses Enable while off, stays latched after the restart",
        "backend",
        bus_off,
        quick=True,
    ),
    Case(
        "error-passive",
        f"the bus server error-passive for {PASSIVE_S:g} s during a jog (frames pass)",
        "backend latches bus_error_passive and holds the arm on the controller's ramp;"
        " stays latched after the bus is back",
        "backend",
        error_passive,
    ),
]
