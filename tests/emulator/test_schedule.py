"""The scheduled loop: the node driven by the real `ScheduledRunner` on a fake clock.

The runner's wait is replaced by one that jumps the clock to the deadline, or to the next
frame's arrival (delivered through `EmulatorNode.receive`, as the receive thread does),
so every wake-up, every frame and every transmission has an exact time. The plant's
trajectory is checked against the closed-form first-order lag.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading

import can
import numpy as np
import pytest

from emulator.config import Hydraulics
from protocol.codec import Codec
from protocol.messages import (
    ControllerState,
    ControlMode,
    ControlRequest,
    EStop,
    MotionCommand,
    Request,
)
from protocol.timing import FixedRateRunner, ScheduledRunner

EXACT = 1e-10  # rad, rad/s: what exact integration leaves (rounding only)
C = 0.05  # rad/s on joint 1: below its acceleration limit, so the lag is exponential
TAU = 0.25  # joint 1's default time constant, s
CODEC = Codec()


class Driver:
    """Runs the harness' node under a `ScheduledRunner` whose waits jump a fake clock."""

    def __init__(self, h) -> None:
        self.h = h
        self.node = h.node
        self.runner = ScheduledRunner(
            self.node.config.lateness_tolerance_s, clock=h.clock, wait=self._wait
        )
        self.node.runner = self.runner
        self.arrivals: list[tuple[float, int, can.Message]] = []
        self._order = itertools.count()
        self.wakes: list[float] = []
        self.sent: list[tuple[float, str, dict]] = []
        self.wake_latency = 0.0  # how late an event frame's wake-up is
        self.end = math.inf
        transmit = self.node._transmit

        def recorded(msg: can.Message) -> None:
            name = CODEC.name_of(msg.arbitration_id)
            self.sent.append((h.clock.now, name, CODEC.decode(msg).signals))
            transmit(msg)

        self.node._transmit = recorded

    def at(self, t: float, message) -> None:
        for frame in self.h.tx.frames(message):
            heapq.heappush(self.arrivals, (t, next(self._order), frame))

    def command_every(self, first: float, last: float, command: MotionCommand) -> None:
        for k in range(round((last - first) / 0.01) + 1):
            self.at(first + k * 0.01, command)

    def _wait(self, timeout: float) -> bool:
        clock = self.h.clock
        target = min(clock.now + timeout, self.end)
        if self.arrivals and self.arrivals[0][0] <= target:
            t, _, frame = heapq.heappop(self.arrivals)
            clock.now = max(clock.now, t)
            self.node.receive(frame, t)
            if self.runner._event.is_set():
                clock.now += self.wake_latency
        else:
            clock.now = target
        if clock.now >= self.end:
            self.runner.stop()
        return True

    def run_until(self, end: float) -> None:
        self.end = end
        self.runner._stop.clear()

        def cycle(now: float) -> float:
            self.wakes.append(now)
            return self.node.cycle(now)

        self.runner.run(cycle)

    def truth(self) -> dict:
        return self.node.truth()  # integrated up to the clock's time

    def times(self, name: str) -> list[float]:
        return [t for t, n, _ in self.sent if n == name]


def lag(t: float, t0: float) -> tuple[float, float]:
    """Joint 1's (speed, travel) at ``t`` after a step demand C at ``t0`` from rest."""
    d = max(t - t0, 0.0)
    decay = math.exp(-d / TAU)
    return C * (1 - decay), C * (d - TAU * (1 - decay))


@pytest.fixture
def driver(make_harness) -> Driver:
    h = make_harness(hydraulics=Hydraulics(deadband=0.0))
    assert h.node.plant.tau[0] == TAU
    return Driver(h)


def enabled(d: Driver) -> float:
    """Boot, ENABLE at an instant between two wake-ups; returns the start time."""
    start = d.node.start_time
    d.at(start + 0.3005, ControlRequest(Request.ENABLE, ControlMode.VELOCITY))
    d.run_until(start + 0.302)
    assert d.node.controller.state == ControllerState.ENABLED
    return start


def test_a_command_acts_from_its_receive_time(driver):
    d = driver
    start = enabled(d)
    q0 = d.truth()["joints_rad"][0]
    received = start + 0.3437  # 3.7 ms after a feedback wake-up, 6.3 ms before the next
    d.command_every(received, received + 0.6, MotionCommand((C, 0, 0, 0, 0, 0)))
    for check in (0.0493, 0.2, 0.55):
        d.run_until(received + check)
        truth = d.truth()
        v, travel = lag(received + check, received)
        assert abs(truth["joint_speeds_rad_s"][0] - v) < EXACT
        assert abs(truth["joints_rad"][0] - q0 - travel) < EXACT
        # Acting from the next millisecond would already be far off: the test can fail.
        assert abs(lag(received + check, received + 0.0003)[0] - v) > 1e4 * EXACT
    # Commands do not wake the loop: it woke on its 10 ms feedback grid only.
    assert not any(abs(w - received) < 1e-9 for w in d.wakes)
    grid = [round((t - start) / 0.01, 6) for t in d.times("UW3_JointPos_A")]
    assert grid == [round(g) for g in grid]


def test_the_watchdog_ramp_starts_exactly_at_expiry(driver):
    d = driver
    start = enabled(d)
    first = start + 0.3437
    last = first + 0.3
    d.command_every(first, last, MotionCommand((C, 0, 0, 0, 0, 0)))
    d.run_until(last + 0.5)
    expiry = last + d.node.config.watchdog_timeout_s
    assert d.node.controller.state == ControllerState.WATCHDOG
    assert any(abs(w - expiry) < 1e-9 for w in d.wakes), "no wake-up at the expiry"
    watchdog = [t for t, n, s in d.sent if n == "UW3_Status" and s["State"] == 3]
    assert abs(watchdog[0] - expiry) < 1e-9, "the WATCHDOG status went out late"
    ramp_start, v0, decel = d.node.plant._ramp
    assert abs(ramp_start - expiry) < 1e-9
    assert abs(v0[0] - lag(expiry, first)[0]) < EXACT
    # At rest exactly when the ramp's cap reaches zero, and confirmed at that instant.
    rest = expiry + v0[0] / decel[0]
    at_rest = [t for t, n, s in d.sent if n == "UW3_JointVel_A" and t > expiry]
    zero = [t for t, n, s in d.sent if n == "UW3_JointVel_A" and t > expiry and not s["J1_Vel"]]
    assert abs(zero[0] - rest) < 1e-9
    assert at_rest[0] < rest  # (the grid's frames before it still reported motion)


def test_an_estop_between_wake_ups_acts_at_its_receive_time_and_is_reported_at_once(driver):
    d = driver
    start = enabled(d)
    first = start + 0.3437
    d.command_every(first, first + 1.0, MotionCommand((C, 0, 0, 0, 0, 0)))
    pressed = first + 0.2466  # between two feedback wake-ups and between two commands
    d.at(pressed, EStop())
    d.run_until(pressed + 0.2)
    assert d.node.controller.state == ControllerState.ESTOP
    assert any(abs(w - pressed) < 1e-12 for w in d.wakes)
    estop = [t for t, n, s in d.sent if n == "UW3_Status" and s["State"] == 4]
    assert abs(estop[0] - pressed) < 1e-12, "the ESTOP status waited for the next wake-up"
    ramp_start, v0, decel = d.node.plant._ramp
    assert ramp_start == pressed
    assert abs(v0[0] - lag(pressed, first)[0]) < EXACT
    assert decel[0] == pytest.approx(d.node.plant.v_max[0] / d.node.config.estop_ramp_s)


def test_delayed_frames_leave_on_their_millisecond(make_harness):
    delay = 0.0234
    d = Driver(make_harness(faults=[f"delay={delay}"]))
    start = d.node.start_time
    d.run_until(start + 0.5)
    sent = [t for t, n, _ in d.sent]
    assert len(sent) > 40
    wakes = np.array(d.wakes)
    for t in sent:  # each left exactly ``delay`` after the wake-up that sent it
        assert np.min(np.abs(wakes - (t - delay))) < 1e-9
    positions = d.times("UW3_JointPos_A")
    phase = {round(((t - start - delay) / 0.01) % 1.0, 6) % 1.0 for t in positions}
    assert phase == {0.0}, "feedback is on its 10 ms grid, delayed by exactly the delay"


def test_a_stuck_joint_starts_at_its_fault_time_between_wake_ups(make_harness):
    stuck_at = 0.6437
    h = make_harness(hydraulics=Hydraulics(deadband=0.0), faults=[f"stuck=1@{stuck_at}"])
    d = Driver(h)
    start = enabled(d)
    first = start + 0.3437
    d.command_every(first, first + 0.6, MotionCommand((C, 0, 0, 0, 0, 0)))
    q0 = d.truth()["joints_rad"][0]
    d.run_until(start + 0.8)
    _, travel = lag(start + stuck_at, first)
    assert abs(d.truth()["joints_rad"][0] - q0 - travel) < EXACT
    assert d.truth()["joint_speeds_rad_s"][0] == 0.0


def test_overruns_count_only_wake_ups_late_beyond_the_tolerance(driver):
    d = driver
    enabled(d)
    tolerance = d.node.config.lateness_tolerance_s
    before = d.runner.stats.overruns
    d.wake_latency = 0.8 * tolerance  # late, but within the tolerance: not an overrun
    t = d.h.clock.now + 0.0043
    d.at(t, EStop())
    d.run_until(t + 0.05)
    assert d.runner.stats.overruns == before
    assert d.runner.stats.worst_s == pytest.approx(0.8 * tolerance)
    d.wake_latency = 1.5 * tolerance  # beyond it: exactly one overrun
    t = d.h.clock.now + 0.0043
    d.at(t, ControlRequest(Request.RESET, ControlMode.VELOCITY))
    d.run_until(t + 0.05)
    assert d.runner.stats.overruns == before + 1
    heartbeat = d.node.heartbeat()
    assert heartbeat.loop_overruns == d.runner.stats.overruns
    assert heartbeat.cycle_jitter_p99_s == d.runner.stats.percentile(99)


def test_wake_ups_follow_the_feedback_rate_not_the_physics_rate(driver):
    d = driver
    start = enabled(d)
    d.command_every(start + 0.31, start + 1.3, MotionCommand((C, 0, 0, 0, 0, 0.1)))
    n = len(d.wakes)
    d.run_until(start + 1.3)
    per_s = (len(d.wakes) - n) / 1.0
    assert per_s <= d.node.config.feedback_rate_hz + d.node.config.slow_rate_hz


def test_the_per_cycle_loop_is_the_fixed_rate_runner(make_harness):
    node = make_harness(loop="per_cycle").node
    assert isinstance(node.runner, FixedRateRunner)
    assert node.runner.period == pytest.approx(1 / node.config.internal_rate_hz)


def test_a_silent_boot_delay_sleeps_on_the_feedback_grid(make_harness):
    d = Driver(make_harness(faults=["boot-delay=0.5"]))
    start = d.node.start_time
    d.run_until(start + 0.4)
    assert d.node.controller.state == ControllerState.BOOT and not d.sent
    assert len(d.wakes) <= 0.4 * d.node.config.feedback_rate_hz + 2
    d.run_until(start + 0.8)
    assert d.node.controller.state == ControllerState.DISABLED
    boot_end = d.node.controller.boot_until
    assert abs(d.times("UW3_Status")[0] - boot_end) < 1e-9  # announced at its instant


def test_a_failing_cycle_latches_fault_without_spinning(driver, monkeypatch):
    d = driver
    start = enabled(d)

    def broken(*_):
        raise RuntimeError("simulated defect")

    monkeypatch.setattr(d.node, "status", broken)
    n = len(d.wakes)
    d.run_until(start + 0.5)
    assert d.node.controller.fault_code.name == "INTERNAL"
    assert len(d.wakes) - n <= 0.2 * d.node.config.feedback_rate_hz + 2


def test_late_bursty_commands_within_the_timeout_never_trip_the_watchdog(driver):
    """Commands delayed 0 .. 80 ms on their way (in order, in bursts): every gap between
    receive times stays under 100 ms, so the arm keeps moving, whenever the loop wakes."""
    d = driver
    start = enabled(d)
    rng = np.random.default_rng(3)
    arrived = start + 0.31
    for k in range(200):
        arrived = max(arrived, start + 0.31 + 0.01 * k + float(rng.uniform(0.0, 0.08)))
        d.at(arrived, MotionCommand((C, 0, 0, 0, 0, 0)))
    d.run_until(start + 0.31 + 2.0)
    assert d.node.controller.state == ControllerState.ENABLED
    assert d.truth()["joint_speeds_rad_s"][0] > 0.9 * C


@pytest.mark.parametrize("uptime_s", [1000.0, 2.0**14 + 422.6273, 2.0**17 + 0.3, 2.0**22 + 0.7])
def test_a_stop_ramp_ends_whatever_the_clock_reads(make_harness, uptime_s):
    """The monotonic clock counts from boot: its rounding grows with the uptime, and the
    physics grid must still advance through a stop ramp (it once stood still past 2**14 s
    of uptime, holding the loop's lock for good). Run in a thread: a stuck loop fails the
    test instead of hanging the suite."""
    h = make_harness(clock_start=uptime_s)
    h.enable()
    h.run(0.3, MotionCommand((0.2, -0.2, 0.2, 0.2, 0.2, 0.2)))
    assert np.abs(h.v).max() > 0.05
    done = threading.Event()

    def stop_and_settle() -> None:
        h.request(Request.SET_MODE, ControlMode.HOLD)
        h.run(0.5)
        done.set()

    threading.Thread(target=stop_and_settle, daemon=True).start()
    assert done.wait(20.0), "the stop ramp did not advance"
    assert not h.v.any(), h.v
