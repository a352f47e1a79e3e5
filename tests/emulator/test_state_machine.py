"""The controller's states, watchdog, e-stop, reset and modes, one cycle at a time."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.messages import (
    ControllerState,
    ControllerStatus,
    ControlMode,
    EStop,
    FaultCode,
    JointVelocities,
    MotionCommand,
    Request,
    RequestResult,
)

MOVE = MotionCommand((0.2, 0.0, 0.0, 0.0, 0.0, 0.0))
ZERO = MotionCommand((0.0,) * 6)
STILL_RAD = 1e-9  # "did not move": the plant's truth changes by less than this


def reported(h) -> ControllerStatus:
    h.client.poll(0.0)
    return h.client.status


def test_boots_disabled_and_refuses_enable_while_booting(harness):
    h = harness
    h.request(Request.ENABLE)
    assert h.state == ControllerState.BOOT
    assert reported(h).request_result == RequestResult.REFUSED
    h.run(h.node.config.boot_time_s)
    assert h.state == ControllerState.DISABLED
    h.request(Request.ENABLE)
    status = reported(h)
    assert (status.state, status.last_request, status.request_result) == (
        ControllerState.ENABLED,
        Request.ENABLE,
        RequestResult.ACCEPTED,
    )


def test_commands_move_the_arm_only_when_enabled(harness):
    h = harness
    h.run(0.3)
    q0 = h.q
    h.run(0.5, MOVE)
    assert np.allclose(h.q, q0, atol=STILL_RAD), "a DISABLED controller moved"
    h.request(Request.ENABLE)
    h.run(1.0, MOVE)
    assert h.q[0] - q0[0] > 0.05
    assert np.allclose(h.q[1:], q0[1:], atol=STILL_RAD)


def test_watchdog_ramps_to_zero_within_budget_and_latches(harness):
    h = harness
    cfg = h.node.config
    h.enable()
    h.run(1.0, MOVE)
    v0 = abs(h.v[0])
    assert v0 > 0.15
    # Commands stop. Just before the timeout the joint is still moving ...
    stopped_at = h.last_command_at
    h.run(stopped_at + cfg.watchdog_timeout_s - 0.003 - h.clock.now)
    assert h.state == ControllerState.ENABLED and abs(h.v[0]) > 0.9 * v0
    # ... and within the timeout plus the ramp (from full speed) every joint is at rest.
    h.run(stopped_at + cfg.watchdog_timeout_s + cfg.stop_ramp_s + 0.001 - h.clock.now)
    assert h.state == ControllerState.WATCHDOG
    assert not h.v.any()
    # The controller said so on the bus: every reported velocity is exactly zero.
    h.client.poll(0.0)
    assert h.client.get(JointVelocities).velocities == (0.0,) * 6
    # Latched: fresh commands do not move it, ENABLE is refused.
    q = h.q
    h.run(0.5, MOVE)
    assert np.allclose(h.q, q, atol=STILL_RAD)
    h.request(Request.ENABLE)
    assert h.state == ControllerState.WATCHDOG
    assert reported(h).request_result == RequestResult.REFUSED


def test_reset_then_enable_resumes_nothing_by_itself(harness):
    h = harness
    h.enable()
    h.run(1.0, MOVE)
    h.run(0.5)  # watchdog
    assert h.state == ControllerState.WATCHDOG
    h.request(Request.RESET)
    assert h.state == ControllerState.DISABLED
    h.request(Request.ENABLE)
    assert h.state == ControllerState.ENABLED
    q = h.q
    h.run(0.05)  # enabled, but no new command yet: the old demand is gone
    assert np.allclose(h.q, q, atol=STILL_RAD)
    h.run(0.5, MOVE)
    assert h.q[0] > q[0] + 0.01


def test_estop_stops_fast_and_latches_until_reset(harness):
    h = harness
    cfg = h.node.config
    h.enable()
    h.run(1.0, MOVE)
    h.estop()
    h.run(cfg.estop_ramp_s)
    assert h.state == ControllerState.ESTOP and not h.v.any()
    h.request(Request.ENABLE)
    assert reported(h).request_result == RequestResult.REFUSED
    q = h.q
    h.run(0.3, MOVE)
    assert np.allclose(h.q, q, atol=STILL_RAD)
    h.request(Request.RESET)
    h.request(Request.ENABLE)
    assert h.state == ControllerState.ENABLED


@pytest.mark.parametrize("before", ["boot", "disabled", "watchdog"])
def test_estop_latches_from_any_state(harness, before):
    h = harness
    if before != "boot":
        h.run(0.3)
    if before == "watchdog":
        h.request(Request.ENABLE)
        h.run(0.3)
        assert h.state == ControllerState.WATCHDOG
    h.estop()
    assert h.state == ControllerState.ESTOP
    h.run(1.0)
    assert h.state == ControllerState.ESTOP


def test_a_replayed_estop_still_stops(harness):
    """Stopping is always safe: an e-stop whose counter is out of step is obeyed."""
    h = harness
    h.enable()
    (frame,) = h.send(EStop())
    h.run(0.01)
    h.request(Request.RESET)
    h.request(Request.ENABLE)
    h.run(0.5, MOVE)
    h.inject(frame)  # the very same bytes again: a repeat
    h.run(0.002)
    assert h.state == ControllerState.ESTOP


def test_hold_mode_stops_and_nothing_resumes_on_return(harness):
    h = harness
    h.enable()
    h.run(1.0, MOVE)
    h.request(Request.SET_MODE, ControlMode.HOLD)
    h.run(0.5, MOVE)  # commands keep coming, but HOLD does not apply them
    assert h.state == ControllerState.ENABLED and reported(h).mode == ControlMode.HOLD
    assert not h.v.any()
    h.request(Request.SET_MODE, ControlMode.VELOCITY)
    assert not h.node.controller._demand.any(), "the old demand came back after HOLD"
    h.run(0.5, MOVE)
    assert h.v[0] > 0.05


def test_disable_ramps_down(harness):
    h = harness
    h.enable()
    h.run(1.0, MOVE)
    h.request(Request.DISABLE)
    h.run(h.node.config.stop_ramp_s)
    assert h.state == ControllerState.DISABLED and not h.v.any()


def test_internal_error_latches_fault_and_stops(harness, monkeypatch):
    h = harness
    h.enable()
    h.run(1.0, MOVE)

    def broken(now, dt):
        raise RuntimeError("simulated defect")

    monkeypatch.setattr(h.node.jaw, "step", broken)
    h.run(0.01, MOVE)
    assert h.state == ControllerState.FAULT
    assert h.node.controller.fault_code == FaultCode.INTERNAL


def test_a_stalled_loop_latches_fault(harness):
    h = harness
    h.enable()
    h.clock.now += h.node.config.overrun_fault_s + 0.1
    h.node.cycle(h.clock.now, 0.001)
    assert h.state == ControllerState.FAULT
    assert h.node.controller.fault_code == FaultCode.LOOP_OVERRUN
