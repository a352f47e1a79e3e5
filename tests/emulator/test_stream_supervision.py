"""A command stream that keeps breaking sequence: two senders on one ID latch FAULT
(COMMAND_SEQUENCE) and stop the arm; an occasional late frame costs only that frame."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from emulator.config import EmulatorConfig
from protocol.client import Transmitter
from protocol.e2e import Verdict
from protocol.messages import ControllerState, ControllerStatus, FaultCode, MotionCommand, Request

JOG = MotionCommand((0.1, 0, 0, 0, 0, 0))
GHOST = MotionCommand((-0.2, 0, 0, 0.3, 0, 0))  # what the second sender would demand
PERIOD_S = 0.01


def jog(h, seconds: float) -> None:
    h.run(seconds, JOG)
    assert h.state == ControllerState.ENABLED and h.v[0] > 0.05


def second_sender(h, lead: int) -> Transmitter:
    """A sender on the same IDs whose counters run ``lead`` ahead of the live sender's."""
    ghost = Transmitter(h.node.bus)
    ghost.counters = {name: (c + lead) % 16 for name, c in h.tx.counters.items()}
    return ghost


def interleave(h, ghost: Transmitter, periods: int) -> tuple[int, int]:
    """Live frames and the second sender's, one of each per ID every period; returns
    (the second sender's frames applied, periods until FAULT or ``periods``)."""
    applied = 0
    for k in range(periods):
        for frame in h.tx.frames(JOG):
            h.node.handle(frame, h.clock.now)
        if h.state == ControllerState.FAULT:
            return applied, k
        for frame in ghost.frames(GHOST):
            applied += (
                h.node.handle(frame, h.clock.now).accepted and h.state != ControllerState.FAULT
            )
        h.run(PERIOD_S)
        if h.state == ControllerState.FAULT:
            return applied, k + 1
    return applied, periods


@pytest.mark.parametrize("lead", range(16))
def test_a_second_sender_on_the_live_stream_latches_fault_and_stops_the_arm(harness, lead):
    """Every alignment of the second sender's counters to the live ones (a replay of a
    recording is such a sender)."""
    h = harness
    h.enable()
    jog(h, 0.5)
    ghost = second_sender(h, lead)
    applied, periods = interleave(h, ghost, 20)
    allowed = h.node.config.e2e_max_window_errors + 1  # per ID, before the window fills
    assert h.state == ControllerState.FAULT, "two interleaved senders were not detected"
    assert h.node.controller.fault_code == FaultCode.COMMAND_SEQUENCE
    assert applied <= 2 * allowed and periods <= h.node.config.e2e_window
    h.run(h.node.config.stop_ramp_s + 0.05, JOG)  # the live sender goes on: ignored
    assert np.all(h.v == 0)
    q = h.q
    h.run(0.5, JOG)
    assert np.array_equal(h.q, q), "moved after the fault"
    status = h.client.get(ControllerStatus)
    assert status.state == ControllerState.FAULT
    assert status.fault_code == FaultCode.COMMAND_SEQUENCE


def test_after_reset_and_enable_a_clean_stream_moves_the_arm_again(harness):
    h = harness
    h.enable()
    jog(h, 0.3)
    interleave(h, second_sender(h, lead=1), 20)
    assert h.state == ControllerState.FAULT
    h.request(Request.RESET)
    h.request(Request.ENABLE)
    assert h.state == ControllerState.ENABLED
    assert h.node.controller.fault_code == FaultCode.NONE
    jog(h, 0.5)


def test_an_occasional_late_frame_costs_only_that_frame(harness):
    """Every tenth frame of each ID arrives behind four newer ones (a re-ordering gateway):
    rejected as out of sequence, and the stream runs on."""
    h = harness
    h.enable()
    jog(h, 0.3)
    held: list = []
    before = h.node.receiver.counts[Verdict.SEQUENCE]
    for k in range(200):
        frames = h.tx.frames(JOG)
        if k % 10 == 0:
            held, frames = frames, []
        elif k % 10 == 4:
            frames += held  # four newer frames of each ID went first
        for frame in frames:
            h.node.handle(frame, h.clock.now)
        h.run(PERIOD_S)
    assert h.node.receiver.counts[Verdict.SEQUENCE] - before == 2 * 20  # each late frame
    assert h.state == ControllerState.ENABLED and h.v[0] > 0.05


def test_while_latched_a_second_sender_changes_nothing(harness):
    h = harness
    h.enable()
    jog(h, 0.3)
    h.run(0.5)  # the commands stop: the watchdog latches
    assert h.state == ControllerState.WATCHDOG
    interleave(h, second_sender(h, lead=1), 20)
    assert h.state == ControllerState.WATCHDOG
    assert h.node.controller.fault_code == FaultCode.NONE


def test_a_window_the_supervision_could_never_fill_is_refused():
    refused = r"e2e_max_window_errors \(5\) must be below e2e_window \(5\)"
    with pytest.raises(ValidationError, match=refused):
        EmulatorConfig(e2e_window=5, e2e_max_window_errors=5)
