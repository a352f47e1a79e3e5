"""Fault injection: the spec grammar, and each fault as seen from the bus and the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulator.faults import KINDS, FaultSpec
from protocol.e2e import Verdict, counter_of
from protocol.messages import (
    ControllerState,
    ControllerStatus,
    FaultCode,
    JointPositions,
    MotionCommand,
    Request,
    RequestResult,
)

INTERNAL_PERIOD = 0.001  # the harness's cycle
EDGE_S = 0.003  # a fault's start/end is seen within a few cycles (float clock, cycle grid)
STILL_RAD = 1e-9  # "did not move": the plant's truth changes by less than this

# What the node sends per period once booted (see EmulatorNode.write and the DBC):
FEEDBACK_FRAMES_PER_PERIOD = 6  # JointPos_A/B, JointVel_A/B, GripperState, Status
SLOW_FRAMES_PER_PERIOD = 2  # RxErrors, Heartbeat

# Reported positions: DBC J2_Pos step, resolver LSB (18 bits) and 6 sigma of its noise.
POS_TOL_RAD = 5e-5 + 2 * math.pi / (1 << 18) + 6 * 1e-5

MOVE_J1_J3 = MotionCommand((0.2, 0.0, 0.2, 0.0, 0.0, 0.0))
MOVE_J2 = MotionCommand((0.0, 0.2, 0.0, 0.0, 0.0, 0.0))
MOVE_J1 = MotionCommand((0.2, 0.0, 0.0, 0.0, 0.0, 0.0))


def frames_seen(h) -> int:
    """Every frame that reached the client, whatever its E2E verdict."""
    h.client.poll(0.0)
    return sum(h.client.receiver.counts.values())


def elapsed(h) -> float:
    return h.clock.now - h.node.start_time


def run_until(h, t_elapsed: float, command: MotionCommand | None = None) -> None:
    """Run the harness up to ``t_elapsed`` seconds after the node started."""
    h.run(round(t_elapsed - elapsed(h), 3), command)


def reported(h) -> ControllerStatus:
    h.client.poll(0.0)
    return h.client.status


# -- FaultSpec.parse -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("drop=0.1", ("drop", 0.1, 0.0, math.inf)),
        ("delay=0.05@2+3", ("delay", 0.05, 2.0, 3.0)),
        ("silence@1.5", ("silence", 0.0, 1.5, math.inf)),
        ("stuck=3", ("stuck", 3.0, 0.0, math.inf)),
        ("encoder=6@0+1", ("encoder", 6.0, 0.0, 1.0)),
        ("boot-delay=2", ("boot-delay", 2.0, 0.0, math.inf)),
        ("corrupt=1", ("corrupt", 1.0, 0.0, math.inf)),
    ],
)
def test_parse_valid_specs(text, expected):
    spec = FaultSpec.parse(text)
    assert (spec.kind, spec.value, spec.start_s, spec.duration_s) == expected


def test_parse_joint_index_is_zero_based():
    assert FaultSpec.parse("stuck=3").joint_index == 2
    assert FaultSpec.parse("encoder=6").joint_index == 5


def test_parsed_spec_is_active_in_its_window_only():
    spec = FaultSpec.parse("silence@1.5+2")
    assert not spec.active(1.49)
    assert spec.active(1.5)
    assert spec.active(3.49)
    assert not spec.active(3.5)


@pytest.mark.parametrize(
    ("text", "allowed"),
    [
        ("bogus", "KIND[=VALUE][@START][+DURATION] with KIND one of " + ", ".join(KINDS)),
        ("drop", "drop takes a value (probability)"),
        ("drop=2", "probability must be in [0, 1]"),
        ("stuck=0", "joint must be 1..6"),
        ("stuck=7", "joint must be 1..6"),
        ("silence=1", "silence takes no value"),
        ("delay=-1", "seconds must be in [0, 3600]"),
        ("drop=0.1@-1", "START >= 0 and DURATION > 0 required"),
        ("drop=0.1+0", "START >= 0 and DURATION > 0 required"),
        ("drop=x", "numbers expected"),
    ],
)
def test_parse_invalid_specs_say_what_is_allowed(text, allowed):
    with pytest.raises(ValueError) as excinfo:
        FaultSpec.parse(text)
    message = str(excinfo.value)
    assert repr(text) in message
    assert allowed in message


@pytest.mark.parametrize("text", ["drop=0.1@nan", "drop=0.1+nan"])
def test_parse_rejects_nan_times(text):
    with pytest.raises(ValueError, match="START >= 0 and DURATION > 0"):
        FaultSpec.parse(text)


@pytest.mark.parametrize("text", ["boot-delay=2@5", "boot-delay=2+1"])
def test_boot_delay_is_start_up_only(text):
    with pytest.raises(ValueError, match="boot-delay takes no START or DURATION"):
        FaultSpec.parse(text)


# -- outgoing-frame faults ---------------------------------------------------------------


def test_drop_all_sends_nothing_but_the_controller_runs(make_harness):
    h = make_harness(faults=["drop=1.0"])
    h.run(0.5)
    assert frames_seen(h) == 0
    assert h.state == ControllerState.DISABLED  # booted all the same


# A 1 s window after boot, DISABLED and idle: 100 feedback and 10 slow periods, give or
# take one of each where the window's edges meet the deadline grid.
WINDOW_S = 1.0


def _window_bounds(h) -> tuple[int, int]:
    cfg = h.node.config
    feedback = WINDOW_S * cfg.feedback_rate_hz
    slow = WINDOW_S * cfg.slow_rate_hz
    nominal = FEEDBACK_FRAMES_PER_PERIOD * feedback + SLOW_FRAMES_PER_PERIOD * slow
    edge = FEEDBACK_FRAMES_PER_PERIOD + SLOW_FRAMES_PER_PERIOD
    return round(nominal) - edge, round(nominal) + edge


def _count_window(h) -> int:
    h.run(0.3)  # past boot: a steady frame pattern
    before = frames_seen(h)
    h.run(WINDOW_S)
    return frames_seen(h) - before


def test_without_faults_the_window_carries_the_nominal_frame_count(harness):
    """The reference for the drop test: the frame-rate model holds with no fault."""
    low, high = _window_bounds(harness)
    assert low <= _count_window(harness) <= high


def test_drop_half_loses_about_half_the_frames(make_harness):
    p_drop = 0.5
    h = make_harness(faults=[f"drop={p_drop}"])
    n_low, n_high = _window_bounds(h)
    # Arrivals ~ Binomial(N, 1 - p): allow 6 sigma (at the largest N) beyond the mean range.
    six_sigma = 6 * math.sqrt(n_high * p_drop * (1 - p_drop))
    low = (1 - p_drop) * n_low - six_sigma
    high = (1 - p_drop) * n_high + six_sigma
    arrived = _count_window(h)
    assert low <= arrived <= high, (arrived, low, high)


def test_corrupt_all_fails_e2e_on_every_frame(make_harness):
    h = make_harness(faults=["corrupt=1.0"])
    h.run(0.5)
    counts = h.client.receiver.counts
    total = frames_seen(h)
    # At least one status per feedback period reached the bus ...
    assert total >= 0.5 * h.node.config.feedback_rate_hz
    # ... and a single flipped bit fails the CRC of each, so none was taken in.
    assert counts[Verdict.CRC] == total
    assert counts[Verdict.OK] == counts[Verdict.LOST] == 0
    assert h.client.latest == {}
    assert h.client.status is None


def test_silence_window_stops_and_resumes_transmission(make_harness):
    start, duration = 0.5, 0.5
    h = make_harness(faults=[f"silence@{start}+{duration}"])

    before = frames_seen(h)
    run_until(h, start - EDGE_S)
    assert frames_seen(h) > before, "no frames before the silence"

    run_until(h, start + EDGE_S)
    during = frames_seen(h)
    run_until(h, start + duration - EDGE_S)
    assert frames_seen(h) == during, "frames during the silence"
    assert h.state == ControllerState.DISABLED  # the controller kept running

    run_until(h, start + duration + EDGE_S)
    after = frames_seen(h)
    resumed_at = h.clock.now
    run_until(h, start + duration + 0.3)
    assert frames_seen(h) > after, "no frames after the silence"
    # The client takes status in again (its E2E sequence catches up within 16 frames).
    assert h.client.received_at["UW3_Status"] > resumed_at
    assert h.client.status.state == ControllerState.DISABLED


@pytest.mark.parametrize("delay_s", [0.0, 0.05])
def test_delay_holds_every_frame_back(make_harness, delay_s):
    h = make_harness(faults=[f"delay={delay_s}"] if delay_s else [])
    # Nothing arrives before the delay has passed since the first frame (first cycle).
    while frames_seen(h) == 0:
        h.run(INTERNAL_PERIOD)
    assert elapsed(h) >= delay_s + INTERNAL_PERIOD - 1e-9

    h.enable()
    h.run(0.3, MOVE_J1)
    frames = h.send(MOVE_J1)
    sent_at = h.clock.now
    counter = counter_of(next(f for f in frames if f.arbitration_id == 256).data)
    assert reported(h).cmd_echo_a != counter
    seen_at = None
    for _ in range(round((delay_s + 0.02) / INTERNAL_PERIOD)):
        h.run(INTERNAL_PERIOD)
        h.client.poll(0.0)
        if h.client.status.cmd_echo_a == counter:
            seen_at = h.clock.now
            break
    assert seen_at is not None, "the command's echo never arrived"
    # Applied (and echoed) in the next cycle; on the bus ``delay_s`` later.
    latency = seen_at - sent_at
    assert delay_s - 1e-9 <= latency <= delay_s + 3 * INTERNAL_PERIOD, latency


# -- plant faults ---------------------------------------------------------------------------


def test_stuck_joint_does_not_move_and_raises_no_fault(make_harness):
    h = make_harness(faults=["stuck=3"])
    h.enable()
    q0 = h.q
    h.run(1.0, MOVE_J1_J3)
    assert h.q[0] - q0[0] > 0.05, "joint 1 should move"
    assert abs(h.q[2] - q0[2]) < STILL_RAD, "stuck joint 3 moved"
    assert h.v[2] == 0.0
    assert h.state == ControllerState.ENABLED
    status = reported(h)
    assert status.state == ControllerState.ENABLED
    assert status.fault_code == FaultCode.NONE
    assert status.joint_faults == (False,) * 6


def test_stuck_joint_moves_again_after_the_fault_ends(make_harness):
    end = 0.6
    h = make_harness(faults=[f"stuck=3@0+{end}"])
    h.enable()
    q0 = h.q
    run_until(h, end - EDGE_S, MOVE_J1_J3)
    assert abs(h.q[2] - q0[2]) < STILL_RAD
    q1 = h.q
    h.run(0.5, MOVE_J1_J3)
    assert h.q[2] - q1[2] > 0.01


def _run_into_fault(h, command: MotionCommand, fault_at: float) -> np.ndarray:
    """Run under ``command`` up to the fault, cycle by cycle across its start; the joint
    positions the fault cycle began with (what the failed resolver froze)."""
    run_until(h, fault_at - 0.02, command)
    for _ in range(round(0.04 / INTERNAL_PERIOD)):
        q_before = h.q
        h.run(INTERNAL_PERIOD)  # the demand stands; the watchdog is 100 ms away
        if h.state == ControllerState.FAULT:
            return q_before
    raise AssertionError("no FAULT around the encoder fault's start")


def test_encoder_failure_faults_stops_and_freezes_the_reading(make_harness):
    fault_at = 1.0
    h = make_harness(faults=[f"encoder=2@{fault_at}"])
    cfg = h.node.config
    h.enable()
    q_frozen = _run_into_fault(h, MOVE_J2, fault_at)
    assert abs(elapsed(h) - fault_at) <= EDGE_S
    assert h.v[1] > 0.1, "J2 should be moving when its resolver fails"
    assert h.node.controller.fault_code == FaultCode.ENCODER_FAILURE

    h.run(cfg.stop_ramp_s + 0.01)
    assert not h.v.any(), "the arm did not ramp to rest"
    assert h.q[1] - q_frozen[1] > 10 * POS_TOL_RAD, "J2 should coast on while stopping"

    status = reported(h)
    assert status.state == ControllerState.FAULT
    assert status.fault_code == FaultCode.ENCODER_FAILURE
    assert status.joint_faults == (False, True, False, False, False, False)
    reported_q = h.client.get(JointPositions).positions
    assert abs(reported_q[1] - q_frozen[1]) <= POS_TOL_RAD, "J2 reading is not frozen"
    others = [0, 2, 3, 4, 5]
    assert np.allclose(np.array(reported_q)[others], h.q[others], atol=POS_TOL_RAD)

    h.request(Request.RESET)
    status = reported(h)
    assert h.state == ControllerState.FAULT
    assert (status.last_request, status.request_result) == (Request.RESET, RequestResult.REFUSED)


@pytest.mark.parametrize(
    ("start", "duration"),
    [(0.0, 1.0), (0.5, 0.5)],  # from power-up (FAULT once BOOT ends), and while ENABLED
)
def test_reset_is_accepted_once_the_encoder_fault_is_over(make_harness, start, duration):
    h = make_harness(faults=[f"encoder=2@{start:g}+{duration:g}"])
    if start > h.node.config.boot_time_s:
        h.enable()
    run_until(h, max(start, h.node.config.boot_time_s) + 0.1)
    assert h.state == ControllerState.FAULT
    h.request(Request.RESET)
    assert reported(h).request_result == RequestResult.REFUSED

    run_until(h, start + duration + 0.05)
    status = reported(h)
    assert status.state == ControllerState.FAULT, "FAULT must stay latched until RESET"
    assert status.joint_faults == (False,) * 6
    h.request(Request.RESET)
    status = reported(h)
    assert h.state == ControllerState.DISABLED
    assert (status.state, status.request_result) == (
        ControllerState.DISABLED,
        RequestResult.ACCEPTED,
    )
    assert status.fault_code == FaultCode.NONE
    # The resolver reads live again.
    h.run(0.02)
    assert abs(h.client.get(JointPositions).positions[1] - h.q[1]) <= POS_TOL_RAD


def test_boot_delay_is_silent_then_boots_disabled(make_harness):
    boot_delay = 1.0
    h = make_harness(faults=[f"boot-delay={boot_delay}"])
    booted_at = h.node.config.boot_time_s + boot_delay
    run_until(h, booted_at - EDGE_S)
    assert frames_seen(h) == 0
    assert h.state == ControllerState.BOOT
    run_until(h, booted_at + 0.05)
    assert frames_seen(h) > 0
    assert reported(h).state == ControllerState.DISABLED


# -- run-time injection ---------------------------------------------------------------------


def test_inject_and_clear_at_run_time(harness):
    h = harness
    h.run(0.3)
    assert frames_seen(h) > 0
    h.node.faults.inject(FaultSpec.parse("silence"))
    h.run(0.01)  # the cycle in flight
    silent = frames_seen(h)
    h.run(0.3)
    assert frames_seen(h) == silent, "frames while silenced"
    h.node.faults.clear()
    h.run(0.3)
    assert frames_seen(h) > silent, "no frames after clear()"
    assert h.client.received_at["UW3_Status"] > h.clock.now - 0.3


def test_clear_by_kind_leaves_the_other_faults(harness):
    h = harness
    h.run(0.3)
    h.node.faults.inject(FaultSpec.parse("silence"))
    h.node.faults.inject(FaultSpec.parse("drop=1"))
    h.run(0.01)
    silent = frames_seen(h)
    h.node.faults.clear("silence")
    h.run(0.3)
    assert frames_seen(h) == silent, "drop=1 was cleared along with silence"
    assert [s.kind for s in h.node.faults.specs] == ["drop"]
    h.node.faults.clear("drop")
    h.run(0.3)
    assert frames_seen(h) > silent
