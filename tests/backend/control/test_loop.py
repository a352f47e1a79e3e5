"""The backend's loop against the emulated controller: teleop, hold, stop, faults, modes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.config import BackendConfig
from backend.control.faults import FaultCode
from backend.control.supervisor import Activity, Mode
from backend.errors import NotReady, WrongMode
from emulator.config import EmulatorConfig
from protocol.codec import Codec, load_database
from protocol.messages import ControllerState, ControlMode, Request, ValveCommand

STILL_RAD = 1e-4  # the arm's truth moves less than this while "still"
J1 = (0.1, 0.0, 0.0, 0.0, 0.0, 0.0)


def teleop_for(loop, velocities, seconds, every=0.05):
    for _ in range(round(seconds / every)):
        loop.backend.teleop(velocities)
        loop.run(every)


def test_teleop_moves_the_joint_and_the_deadman_stops_it(loop):
    loop.enable()
    q0 = loop.q_true
    teleop_for(loop, J1, 1.0)
    assert loop.q_true[0] - q0[0] > 0.05
    assert np.allclose(loop.q_true[1:], q0[1:], atol=1e-3)
    # No more commands: after the deadman window the backend holds, the arm comes to rest.
    loop.run(loop.backend.config.deadman_s + 1.0)
    assert loop.backend.activity == Activity.HOLD
    rest = loop.q_true
    loop.run(2.0)
    assert np.allclose(loop.q_true, rest, atol=STILL_RAD), "the arm crept after the deadman"
    assert loop.controller_state == ControllerState.ENABLED  # the watchdog stayed fed


def test_teleop_in_assist_mode_is_refused_and_changes_nothing(loop):
    loop.enable()
    loop.backend.set_mode(Mode.ASSIST)
    q0 = loop.q_true
    with pytest.raises(WrongMode, match="tele-operation needs mode 'teleop'"):
        loop.backend.teleop(J1)
    loop.run(0.5)
    assert np.allclose(loop.q_true, q0, atol=STILL_RAD)
    assert loop.backend.supervisor.mode == Mode.ASSIST


@pytest.mark.parametrize(
    "velocities", [(math.nan, 0, 0, 0, 0, 0), (1.0, 0, 0, 0, 0, 0), (0.1,) * 5]
)
def test_bad_teleop_values_are_refused(loop, velocities):
    loop.enable()
    with pytest.raises(ValueError):
        loop.backend.teleop(velocities)
    assert loop.backend.activity == Activity.HOLD


def test_teleop_before_enable_is_refused(loop):
    loop.run(0.3)
    with pytest.raises(NotReady, match="DISABLED"):
        loop.backend.teleop(J1)


def test_stop_ends_teleop_at_once_and_nothing_resumes(loop):
    loop.enable()
    teleop_for(loop, J1, 0.6)
    loop.backend.stop()
    loop.run(1.0)
    rest = loop.q_true
    loop.run(1.0)
    assert np.allclose(loop.q_true, rest, atol=STILL_RAD)
    assert loop.backend.activity == Activity.HOLD


def test_stop_asks_the_controller_for_hold_at_once_not_at_the_next_cycle(loop):
    loop.enable()
    teleop_for(loop, J1, 0.3)
    cycles = loop.backend.manager.cycles
    loop.backend.stop()
    codec = Codec()
    frames = []
    while (msg := loop.emulator_bus.recv(0)) is not None:
        frames.append(codec.decode(msg))
    assert loop.backend.manager.cycles == cycles, "a cycle ran: the test proves nothing"
    requests = [f.signals for f in frames if f.name == "UW3_ControlRequest"]
    assert requests, [f.name for f in frames]
    assert requests[-1]["Request"] == Request.SET_MODE
    assert requests[-1]["Mode"] == ControlMode.HOLD


def test_after_an_estop_motion_is_refused_at_once_until_enable(loop):
    """Refused from the moment of the e-stop, not from when the controller's status
    confirms it (a teleop in between must not be answered "commanded")."""
    loop.enable()
    loop.backend.estop()
    with pytest.raises(NotReady, match="e-stop"):
        loop.backend.teleop(J1)
    loop.run(0.3)
    with pytest.raises(NotReady):
        loop.backend.teleop(J1)
    loop.enable()
    loop.backend.teleop(J1)  # Enable / reset is the way back


def test_stale_feedback_faults_one_loop_period_after_the_derived_limit(loop):
    loop.enable()
    loop.emulator_running = False  # the controller falls silent (its own watchdog acts)
    silent_at = loop.clock.now
    assert loop.run(1.0, lambda lp: lp.backend.fault is not None)
    # The limit: the DBC's feedback cycle time (read here with cantools directly) plus the
    # configured jitter budget; the loop notices it at its next cycle at the latest.
    cycle_s = load_database().get_message_by_name("UW3_JointPos_A").cycle_time / 1000
    limit_s = cycle_s + loop.backend.config.feedback_jitter_budget_s
    silent_for, loop_period_s = loop.clock.now - silent_at, 1 / loop.backend.config.loop_rate_hz
    assert silent_for >= limit_s - cycle_s - loop_period_s  # not before the limit
    assert silent_for <= limit_s + loop_period_s + 1e-6  # and at the first cycle after it
    assert loop.backend.fault.code == FaultCode.STALE_FEEDBACK
    assert loop.backend.fault.code == FaultCode.STALE_FEEDBACK
    with pytest.raises(NotReady, match="faulted"):
        loop.backend.teleop(J1)


def test_a_controller_estop_latches_a_fault_until_enable(loop):
    loop.enable()
    teleop_for(loop, J1, 0.3)
    loop.backend.estop()
    assert loop.run(0.2, lambda lp: lp.controller_state == ControllerState.ESTOP)
    loop.run(0.3)
    assert loop.backend.fault.code == FaultCode.CONTROLLER_LATCHED
    assert loop.backend.fault.code == FaultCode.CONTROLLER_LATCHED
    assert "ESTOP" in loop.backend.fault.text  # and the text names the state
    rest = loop.q_true
    loop.run(1.0)
    assert np.allclose(loop.q_true, rest, atol=STILL_RAD)
    loop.backend.supervisor.enable()
    assert loop.run(2.0, lambda lp: lp.controller_state == ControllerState.ENABLED)
    loop.run(0.5)
    assert loop.backend.fault is None
    assert np.allclose(loop.q_true, rest, atol=STILL_RAD), "something resumed after enable"


def test_soft_limits_hold_against_teleop(make_loop):
    config = BackendConfig(soft_limit_margin_deg=5.0)
    loop = make_loop(
        backend=config,
        emulator=EmulatorConfig(initial_positions_deg=[50.0, 20.0, -60.0, 40.0, 0.0, 0.0]),
    )
    loop.enable()
    teleop_for(loop, (0.25, 0, 0, 0, 0, 0), 3.0)
    soft_upper = loop.backend.limits.soft_upper[0]
    assert loop.q_true[0] <= soft_upper + 2e-3  # the lag may carry it a hair past
    assert loop.q_true[0] > soft_upper - 0.02  # and it did get there
    assert not loop.node.plant.at_max[0]


def test_mode_switch_clears_teleop_and_holds(loop):
    loop.enable()
    teleop_for(loop, J1, 0.4)
    loop.backend.set_mode(Mode.ASSIST)
    assert loop.backend.activity == Activity.HOLD
    loop.run(1.0)
    rest = loop.q_true
    loop.run(1.0)
    assert np.allclose(loop.q_true, rest, atol=STILL_RAD)


def test_teleop_drives_the_jaw_while_held_and_stops_it_on_release(loop):
    loop.enable()
    for _ in range(10):  # 0.5 s of "open" at the jaw's 50 mm/s
        loop.backend.teleop((0.0,) * 6, jaw=ValveCommand.OPEN)
        loop.run(0.05)
    loop.run(loop.backend.config.deadman_s + 0.05)  # released: the deadman runs out
    opened = loop.node.jaw.opening
    assert opened > 0.015
    loop.run(1.0)  # and the jaw holds where it is
    assert loop.node.jaw.opening == pytest.approx(opened, abs=0.003)
    assert loop.backend.activity == Activity.HOLD
