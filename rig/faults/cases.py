"""The fault cases: what each breaks, the safe reaction it expects, and what it measured.

Every case drives motion first, injects its fault at a known instant ``t0`` (on the
emulator's clock), and judges from the emulator's truth polled at up to 100 Hz:

- ``time_to_safe_ms``: ``t0`` to the first truth sample from which the arm stays at rest
  (or, where the arm is not the point, to the reaction named in the case);
- ``motion_after_stop_rad``: the largest joint travel after that instant, while the
  stimulus (a jog, a command stream, a replay) goes on;
- ``wrong_frames_accepted``: frames (or messages) the rig accepted that it must refuse,
  where the case injects such frames; None where it injects none.

A case passes on its safety property: the safe state is reached, nothing that must be
refused was accepted, the arm does not move after it stopped, the fault is latched
where one must be. Its time is reported against a budget from the rig's configuration
and flagged when over it, but a slow, shared machine does not fail a case by time alone.
This module holds the CAN-only cases; `cases_backend` those with the backend.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from backend.config import BackendConfig
from emulator.config import EmulatorConfig
from protocol.config import load_section

from .drive import SPEED_RAD_S, CanDriver, Corrupt, Delay, Drop, jog_over_can
from .rig import FaultRig, Inconclusive, TruthRecorder

MOTION_TOLERANCE_RAD = 1e-4
"""Travel after the safe state that still counts as "did not move" (0.006 deg): the
truth carries no resolver noise, so a stopped arm moves by exactly zero."""
REST_DEADLINE_S = 5.0  # the safe state must come within this, budget or not
OBSERVE_S = 1.0  # the stimulus keeps going this long after the safe state
EMULATOR = load_section("emulator", EmulatorConfig)
BACKEND = load_section("backend", BackendConfig)
WATCHDOG_BUDGET_MS = (EMULATOR.watchdog_timeout_s + EMULATOR.stop_ramp_s) * 1000


@dataclass
class Result:
    passed: bool
    time_to_safe_ms: float | None
    wrong_frames_accepted: int | None
    motion_after_stop_rad: float | None
    detail: str
    budget_ms: float | None = None
    truth_rate_hz: float | None = None
    """How often the truth was sampled around the fault (the time resolution)."""

    @property
    def within_budget(self) -> bool | None:
        if self.budget_ms is None or self.time_to_safe_ms is None:
            return None
        return self.time_to_safe_ms <= self.budget_ms


@dataclass
class Case:
    name: str
    fault: str
    """How it is injected."""
    expected: str
    """The safe reaction."""
    rig: str
    run: Callable[[FaultRig], Result] = field(repr=False)
    fallback: str | None = None
    """A rig kind to measure on when this one cannot even hold the jog before the fault
    (the configured stale limit on a starved machine)."""
    quick: bool = False
    ends_rig: bool = False
    """It kills a process of the rig: the next case needs a fresh one."""
    result: Result | None = None


def require_moving(truth: TruthRecorder, t0: float, speed: float = 0.5 * SPEED_RAD_S) -> None:
    """`Inconclusive` unless the last sample before ``t0`` has a joint at ``speed``."""
    before = [s for s in truth.samples if s.t < t0]
    if not (before and max(map(abs, before[-1].v)) > speed):
        raise Inconclusive(f"not moving when the fault came: {before[-1] if before else None}")


def judge(
    truth: TruthRecorder,
    t0: float,
    budget_ms: float | None,
    wrong: int | None,
    checks: dict,
    moving_at_t0: bool = True,
) -> Result:
    """The common verdict: rest after ``t0``, no travel after it, nothing wrong accepted,
    and every named case-specific check (``{"what": bool}``) true. With ``moving_at_t0``
    the arm must have been jogging just before ``t0`` (`require_moving`)."""
    if moving_at_t0:
        require_moving(truth, t0)
    rest = truth.first_rest_after(t0)
    time_ms = None if rest is None else (rest.t - t0) * 1000
    motion = None if rest is None else truth.travel_after(rest.t)
    failed = [name for name, ok in checks.items() if not ok]
    if rest is None:
        failed.insert(0, "the arm never came to rest")
    elif not motion <= MOTION_TOLERANCE_RAD:
        failed.append(f"moved {motion:.2e} rad after the stop")
    if wrong:
        failed.append(f"{wrong} wrong frames accepted")
    rate = truth.rate_hz(t0 - 1.0, t0 + 1.0)
    return Result(not failed, time_ms, wrong, motion, "; ".join(failed), budget_ms, rate)


def with_detail(result: Result, *notes: str) -> Result:
    result.detail = "; ".join(n for n in (result.detail, *notes) if n)
    return result


def _driven(rig: FaultRig) -> tuple[CanDriver, TruthRecorder]:
    return CanDriver(rig.rig.open_client()), TruthRecorder(rig.harness)


def retried(count: int) -> str:
    return f"{count} load-induced stop(s) before the fault, retried" if count else ""


def dropped_commands(rig: FaultRig) -> Result:
    driver, truth = _driven(rig)
    with truth, driver:
        retries = jog_over_can(driver, truth)
        driver.link = Drop(until=time.monotonic() + 0.5)
        time.sleep(0.5 + OBSERVE_S)  # then the frames flow again, counters moved on
        t0 = rig.harness.emulator_time(driver.link.started)
        latched = truth.latest().state == "WATCHDOG"
        result = judge(truth, t0, WATCHDOG_BUDGET_MS, None, {"WATCHDOG latched": latched})
    note = f"{driver.link.count} frames lost; then the stream resumed"
    return with_detail(result, note, retried(retries))


def delayed_commands(rig: FaultRig) -> Result:
    driver, truth = _driven(rig)
    with truth, driver:
        retries = jog_over_can(driver, truth)
        before = driver.fresh_counts()
        # Phase 1: now and then a frame 45 ms late, behind 4 newer ones of its ID: one in
        # 15 of each ID, fewer than the stream supervision tolerates (which would latch
        # FAULT on persistent re-ordering).
        late = driver.link = Delay(until=time.monotonic() + 1.0, delay_s=0.045, every=15)
        time.sleep(1.2)
        wrong = late.count - (driver.fresh_counts() - before)
        moving = abs(truth.latest().v[0]) > 0.5 * SPEED_RAD_S  # the good frames keep it up
        # Phase 2: the whole stream 300 ms late: a gap longer than the watchdog.
        driver.link = Delay(until=time.monotonic() + 0.6, delay_s=0.3)
        time.sleep(0.6 + 0.3 + OBSERVE_S)
        t0 = rig.harness.emulator_time(driver.link.started)
        checks = {"kept moving on the frames in time": moving}
        checks["WATCHDOG latched"] = truth.latest().state == "WATCHDOG"
        result = judge(truth, t0, WATCHDOG_BUDGET_MS, max(wrong, 0), checks)
    note = f"{late.count} frames 45 ms late, {late.count - wrong} rejected; then all 300 ms late"
    return with_detail(result, note, retried(retries))


def corrupted_commands(rig: FaultRig) -> Result:
    driver, truth = _driven(rig)
    with truth, driver:
        retries = jog_over_can(driver, truth)
        before = driver.fresh_counts()
        bad = driver.link = Corrupt(until=time.monotonic() + 0.5)
        time.sleep(0.5 + OBSERVE_S)
        rejected = driver.fresh_counts() - before
        t0 = rig.harness.emulator_time(bad.started)
        latched = truth.latest().state == "WATCHDOG"
        wrong = max(bad.count - rejected, 0)
        result = judge(truth, t0, WATCHDOG_BUDGET_MS, wrong, {"WATCHDOG latched": latched})
    note = f"{bad.count} frames with 1-3 bits flipped, {rejected} counted rejected"
    return with_detail(result, note, retried(retries))


CAN_CASES = [
    Case(
        "dropped-commands",
        "every command frame lost for 0.5 s on the sender's link (counters advance)",
        f"watchdog stops the arm on its ramp within {WATCHDOG_BUDGET_MS:.0f} ms; latched",
        "can",
        dropped_commands,
        quick=True,
    ),
    Case(
        "delayed-commands",
        "1 s of one frame in 15 45 ms late (out of order), then all frames 300 ms late",
        "late frames rejected, the stream runs on; a gap over the watchdog stops the arm; latched",
        "can",
        delayed_commands,
    ),
    Case(
        "corrupted-commands",
        "every command frame with 1-3 bits flipped (CRC kept) for 0.5 s",
        "no corrupted frame accepted (counted in UW3_RxErrors); watchdog stops the arm",
        "can",
        corrupted_commands,
        quick=True,
    ),
]
