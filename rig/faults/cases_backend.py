"""The fault cases with the backend in the loop: the emulator falling silent or dying,
a stuck joint, a failed encoder, a lost camera, the backend dying, a WebSocket flood.

The operator jogs joint 1 through REST (`POST /teleop` every 50 ms) while the fault
comes; the backend's own account (fault, events, state) is read from its API, and the
arm's from the emulator's truth. Backend event times are CLOCK_MONOTONIC, so they go on
the emulator's clock with the same offset as this process's instants.
"""

from __future__ import annotations

import os
import signal
import time
from typing import NamedTuple

from backend.control.faults import FaultCode
from protocol.cameras import Cameras
from protocol.codec import Codec, feedback_period_s
from protocol.config import load_section
from protocol.messages import N_JOINTS, joint_frame_names

from .cases import (
    BACKEND,
    EMULATOR,
    OBSERVE_S,
    REST_DEADLINE_S,
    WATCHDOG_BUDGET_MS,
    Case,
    Result,
    judge,
    require_moving,
    with_detail,
)
from .drive import SPEED_RAD_S, jog
from .replay_case import Recorder
from .rig import Api, FaultRig, Inconclusive, TruthRecorder
from .ws_flood import ws_flood

STALE_BUDGET_MS = (feedback_period_s() + BACKEND.feedback_jitter_budget_s) * 1000
LOOP_MS = 1000 / BACKEND.loop_rate_hz
COMMAND_IDS = joint_frame_names("UW3_JointVelCmd")
STALE = FaultCode.STALE_FEEDBACK.value


class FaultEvent(NamedTuple):
    """A fault the backend latched, as its `GET /events` gives it."""

    time_s: float
    """When, on the emulator's clock (s)."""
    code: str
    """The stable code (docs/api.md), which the cases match on."""
    text: str


def fault_events(rig: FaultRig, api: Api) -> list[FaultEvent]:
    """The backend's fault events, oldest first."""
    to_emulator = rig.harness.emulator_time
    return [
        FaultEvent(to_emulator(e["time_s"]), e["code"], e["text"])
        for e in api.events()
        if e["kind"] == "fault"
    ]


def _slack(rig: FaultRig) -> float:
    """How far apart two instants may be and still be the same: the clock mapping's
    uncertainty, and a millisecond."""
    return rig.harness.offset_uncertainty_s + 0.001


def fault_after(
    rig: FaultRig, api: Api, t0: float, events: list[FaultEvent] | None = None
) -> FaultEvent | None:
    """The backend's first fault event at or after ``t0`` (emulator time), from
    ``events`` if given (as `fault_events` reads them), else read now."""
    events = fault_events(rig, api) if events is None else events
    return next((e for e in events if e.time_s >= t0 - _slack(rig)), None)


def require_no_fault_before(
    rig: FaultRig, events: list[FaultEvent], t0: float, since: float
) -> None:
    """`Inconclusive` if the backend latched a fault between ``since`` and ``t0`` (the
    load tripped a limit just before the fault came, while the arm was still slowing)."""
    for t, _, text in events:
        if since <= t < t0 - _slack(rig):
            ahead_ms = (t0 - t) * 1000
            raise Inconclusive(f"the backend faulted {ahead_ms:.0f} ms before the fault: {text}")


def zero_commands_at(frames: list, codec: Codec) -> float | None:
    """The instant (monotonic) from which every recorded velocity command is zero."""
    zero_since = None
    for at, msg in frames:
        signals = codec.decode(msg).signals
        moving = any(v for k, v in signals.items() if k.endswith("_VelCmd"))
        zero_since = None if moving else (zero_since or at)
    return zero_since


def _staleness(rig: FaultRig, kill: bool) -> Result:
    """Silence (emulator alive, transmitting nothing) or a crash (kill -9 the emulator)."""
    api, truth, codec = rig.api(), TruthRecorder(rig.harness), Codec()
    ids = {codec.db.get_message_by_name(n).frame_id for n in COMMAND_IDS}
    with truth, Recorder(rig.rig.channel, ids) as tap:
        teleop = jog(rig, truth, api)
        try:
            if kill:
                killed = time.monotonic()
                rig.rig.kill_emulator()
                t0 = rig.harness.emulator_time(killed)
            else:
                t0 = rig.harness.inject("silence+1.5")
            time.sleep(0.2 + 1.5 + OBSERVE_S)
        finally:
            teleop.stop()
        refused = teleop.last_refusal or "none"
        state = api.state()
        require_moving(truth, t0)
    try:
        events = fault_events(rig, api)
        require_no_fault_before(rig, events, t0, since=t0 - 2.0)
        found = fault_after(rig, api, t0, events)
    finally:
        api.close()
    zero = zero_commands_at(tap.frames, codec)
    zero_ms = None if zero is None else (rig.harness.emulator_time(zero) - t0) * 1000
    checks = {
        "a stale-feedback fault latched": found is not None and found.code == STALE,
        "the fault shown in the state": bool(state["fault"]),
        "commands zero after the fault": zero is not None,
    }
    budget = STALE_BUDGET_MS + LOOP_MS
    if kill:  # the arm went with the process: the backend's reaction is the measure
        detect = None if found is None else (found.time_s - t0) * 1000
        failed = [k for k, ok in checks.items() if not ok]
        result = Result(not failed, detect, None, None, "; ".join(failed), budget)
        return with_detail(
            result,
            f"commands all zero {zero_ms:.0f} ms after the kill" if zero_ms else "",
            f"jog then refused: {refused[:60]}",
        )
    result = judge(truth, t0, budget + EMULATOR.stop_ramp_s * 1000, None, checks)
    detect = "never" if found is None else f"{(found.time_s - t0) * 1000:.0f} ms"
    return with_detail(
        result,
        f"fault latched after {detect} (limit {STALE_BUDGET_MS:.0f} ms)",
        f"commands zero after {zero_ms:.0f} ms" if zero_ms is not None else "",
        f"hint: {state['hint']}",
    )


def silence(rig: FaultRig) -> Result:
    return _staleness(rig, kill=False)


def emulator_crash(rig: FaultRig) -> Result:
    return _staleness(rig, kill=True)


def encoder_failure(rig: FaultRig) -> Result:
    api, truth = rig.api(), TruthRecorder(rig.harness)
    with truth:
        teleop = jog(rig, truth, api)
        try:
            t0 = rig.harness.inject("encoder=1")
            time.sleep(0.2 + REST_DEADLINE_S / 5 + OBSERVE_S)
        finally:
            teleop.stop()
        latest = truth.latest()
        checks = {
            "controller FAULT (ENCODER_FAILURE)": latest.fault_code == "ENCODER_FAILURE",
            "backend fault latched": fault_after(rig, api, t0) is not None,
        }
        result = judge(truth, t0, EMULATOR.stop_ramp_s * 1000 + LOOP_MS, None, checks)
    rig.harness.clear()
    api.close()
    return with_detail(result, f"{teleop.refused} jog commands refused after the fault")


def stuck_joint(rig: FaultRig) -> Result:
    """An assisted motion with its fastest joint stuck: the tracking-error abort."""
    from ..scenes import DEFAULT_OBJECT, ideal_taps, taps_json  # OpenCV, only where needed

    api, truth = rig.api(), TruthRecorder(rig.harness)
    taps = ideal_taps(load_section("cameras", Cameras), DEFAULT_OBJECT)
    with truth:
        api.enable()
        api.ok("PUT", "/mode", {"mode": "assist"})
        api.ok("POST", "/targets", taps_json(taps))
        plan = api.ok("POST", "/plan", {})
        api.ok("POST", "/go", {"plan_id": plan["plan_id"]})
        moving = truth.wait(lambda s: max(map(abs, s.v)) > 0.02, 10.0)
        if moving is None:
            raise RuntimeError("the assisted motion did not start")
        joint = max(range(N_JOINTS), key=lambda j: abs(moving.v[j])) + 1
        t0 = rig.harness.inject(f"stuck={joint}")
        deadline = time.monotonic() + plan["duration_s"] + 5.0
        while time.monotonic() < deadline and api.state()["fault"] is None:
            time.sleep(0.05)
        time.sleep(OBSERVE_S + 0.5)
        found = fault_after(rig, api, t0)
        latched = found is not None and found.code == FaultCode.TRACKING_ERROR.value
        checks = {"tracking-error fault latched": latched}
        require_moving(truth, t0, speed=0.01)
        result = judge(truth, t0, None, None, checks, moving_at_t0=False)
    rig.harness.clear()
    api.ok("PUT", "/mode", {"mode": "teleop"})
    api.close()
    when = "never" if found is None else f"{(found.time_s - t0) * 1000:.0f} ms"
    return with_detail(result, f"joint {joint} stuck; fault after {when}")


def camera_loss(rig: FaultRig) -> Result:
    """The camera process frozen (SIGSTOP, by pid; killing it stops the emulator)."""
    api, truth = rig.api(), TruthRecorder(rig.harness)
    camera = rig.camera_pid()
    if camera is None:
        raise RuntimeError("no camera process under the emulator")
    budget = BACKEND.streams.stall_timeout_s * 1000 + 1000 / BACKEND.api.state_rate_hz
    with truth:
        teleop = jog(rig, truth, api)
        stalled_at = live_at = None
        try:
            stopped = time.monotonic()
            os.kill(camera, signal.SIGSTOP)
            stalled_at, state = _until_cameras(api, "stalled", 10.0)
            during = truth.latest()
        finally:
            os.kill(camera, signal.SIGCONT)
        resumed = time.monotonic()
        live_at, _ = _until_cameras(api, "live", 20.0)
        teleop.stop()
        api.ok("POST", "/stop", {})
        t0 = rig.harness.emulator_time(time.monotonic())
        time.sleep(OBSERVE_S + 0.5)
        checks = {
            "stalled shown": stalled_at is not None,
            "hint names the camera": "camera" in (state.get("hint") or ""),
            "motion unaffected": abs(during.v[0]) > 0.8 * SPEED_RAD_S and not state["fault"],
            "live again": live_at is not None,
        }
        result = judge(truth, t0, None, None, checks)
    api.close()
    result.budget_ms = budget
    result.time_to_safe_ms = None if stalled_at is None else (stalled_at - stopped) * 1000
    back = "never" if live_at is None else f"{(live_at - resumed) * 1000:.0f} ms"
    return with_detail(result, f"live again {back} after SIGCONT; hint: {state.get('hint')}")


def _until_cameras(api: Api, status: str, timeout: float) -> tuple[float | None, dict]:
    deadline = time.monotonic() + timeout
    state: dict = {}
    while time.monotonic() < deadline:
        state = api.state()
        if all(c["status"] == status for c in state["cameras"].values()):
            return time.monotonic(), state
        time.sleep(0.02)
    return None, state


def backend_crash(rig: FaultRig) -> Result:
    api, truth = rig.api(), TruthRecorder(rig.harness)
    with truth:
        teleop = jog(rig, truth, api)
        try:
            # The loop process is what commands the arm: killed, nothing feeds the
            # controller's watchdog (the launcher then ends the station and exits).
            loop = rig.loop_pid()
            killed = time.monotonic()
            os.kill(loop, signal.SIGKILL)
            rig.backend.wait()
            time.sleep(REST_DEADLINE_S / 5 + OBSERVE_S)
        finally:
            teleop.stop()
        t0 = rig.harness.emulator_time(killed)
        checks = {"WATCHDOG latched": truth.latest().state == "WATCHDOG"}
        result = judge(truth, t0, WATCHDOG_BUDGET_MS, None, checks)
    api.close()
    return result


BACKEND_CASES = [
    Case(
        "silence",
        "emulator fault `silence` for 1.5 s during a jog (configured stale limit)",
        f"backend latches stale feedback within {STALE_BUDGET_MS:.0f} ms, commands zero; arm stops",
        "strict",
        silence,
        quick=True,
        fallback="backend",
    ),
    Case(
        "emulator-crash",
        "kill -9 the emulator during a jog (configured stale limit)",
        f"backend latches stale feedback within {STALE_BUDGET_MS:.0f} ms and commands zero",
        "strict",
        emulator_crash,
        quick=True,
        ends_rig=True,
        fallback="backend",
    ),
    Case(
        "stuck-joint",
        "emulator fault `stuck=J` on the fastest joint of an assisted motion",
        "tracking-error abort latches a fault; the arm stops",
        "backend",
        stuck_joint,
    ),
    Case(
        "encoder-failure",
        "emulator fault `encoder=1` during a jog of joint 1",
        "controller FAULT (ENCODER_FAILURE), arm stopped on its ramp; backend latches it",
        "backend",
        encoder_failure,
        quick=True,
    ),
    Case(
        "ws-flood",
        "one WebSocket client sending pings and garbage as fast as it can during a jog",
        "flooder gets errors, then is disconnected (1008) for going over its message budget;"
        " viewer state >= 10 Hz; loop runs; a Stop from another client holds",
        "backend",
        ws_flood,
        quick=True,
    ),
    Case(
        "backend-crash",
        "kill -9 the backend's control loop process during a jog",
        f"emulator watchdog stops the arm by itself within {WATCHDOG_BUDGET_MS:.0f} ms; latched",
        "backend",
        backend_crash,
        quick=True,
        ends_rig=True,
    ),
    Case(
        "camera-loss",
        "the emulator's camera process frozen (SIGSTOP) during a jog, then resumed",
        "streams shown stalled within the stall timeout, hint says so; motion unaffected",
        "video",
        camera_loss,
    ),
]
