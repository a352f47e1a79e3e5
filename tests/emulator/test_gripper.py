"""The jaw and the gripping tool: the actuator model alone, then through the node."""

from __future__ import annotations

import pytest

from emulator.gripper import Actuator
from protocol.messages import (
    ActuatorState,
    ControllerState,
    GripperState,
    MotionCommand,
    ValveCommand,
)

DT = 0.001  # integration step of the unit tests (the node's internal period)
FLOAT_TOL = 1e-9  # accumulated rounding of a few thousand small steps
JAW_MAX_M = 0.1  # the jaw's full stroke (EmulatorNode builds the jaw with this maximum)
JAW_RES_M = 1e-5  # DBC JawOpening step
TOOL_RES = 0.005  # DBC ToolOpening step
COMMAND_PERIOD_S = 0.01  # the harness's command period (= the feedback period, 100 Hz)

ZERO = (0.0,) * 6
OPEN_JAW = MotionCommand(ZERO, jaw=ValveCommand.OPEN)
CLOSE_TOOL = MotionCommand(ZERO, tool=ValveCommand.CLOSE)


def run(actuator: Actuator, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        actuator.step(DT)


def jaw(opening: float, command: ValveCommand, **kw) -> Actuator:
    return Actuator(opening=opening, maximum=JAW_MAX_M, rate=0.05, command=command, **kw)


# -- the actuator model -----------------------------------------------------------------------


def test_open_moves_at_its_rate_then_stops_at_maximum():
    a = jaw(0.0, ValveCommand.OPEN)
    run(a, 1.0)
    assert a.opening == pytest.approx(a.rate * 1.0, abs=FLOAT_TOL)
    assert a.state == ActuatorState.OPENING
    run(a, 1.5)  # 2.5 s at 0.05 m/s would be 0.125 m: clipped at the maximum
    assert a.opening == JAW_MAX_M
    assert a.state == ActuatorState.OPEN


def test_close_moves_at_its_rate_then_stops_closed():
    a = jaw(JAW_MAX_M, ValveCommand.CLOSE)
    run(a, 1.0)
    assert a.opening == pytest.approx(JAW_MAX_M - a.rate * 1.0, abs=FLOAT_TOL)
    assert a.state == ActuatorState.CLOSING
    run(a, 1.5)
    assert a.opening == 0.0
    assert a.state == ActuatorState.CLOSED


@pytest.mark.parametrize(
    ("opening", "state"),
    [
        (0.04, ActuatorState.STOPPED),
        (0.0, ActuatorState.CLOSED),
        (JAW_MAX_M, ActuatorState.OPEN),
    ],
)
def test_stop_holds(opening, state):
    a = jaw(opening, ValveCommand.STOP)
    run(a, 1.0)
    assert a.opening == opening
    assert a.state == state


def test_closing_on_an_object_stops_blocked():
    block_at = 0.03
    a = jaw(JAW_MAX_M, ValveCommand.CLOSE, block_at=block_at)
    run(a, 1.0)
    assert a.state == ActuatorState.CLOSING
    run(a, 2.0)  # long enough to have closed fully with nothing in between
    assert a.opening == block_at
    assert a.state == ActuatorState.BLOCKED
    a.command = ValveCommand.OPEN  # it may always open away from the object
    run(a, 0.1)
    assert a.opening == pytest.approx(block_at + a.rate * 0.1, abs=FLOAT_TOL)
    assert a.state == ActuatorState.OPENING


@pytest.mark.parametrize("command", [ValveCommand.OPEN, ValveCommand.CLOSE])
def test_failed_actuator_does_not_move(command):
    a = jaw(0.04, command, failed=True)
    run(a, 1.0)
    assert a.opening == 0.04
    assert a.state == ActuatorState.STOPPED


# -- through the node --------------------------------------------------------------------------


def gripper(h) -> GripperState:
    h.client.poll(0.0)
    return h.client.get(GripperState)


def test_jaw_opens_at_its_speed_to_full_open(harness):
    h = harness
    speed = h.node.config.gripper.jaw_speed_m_s
    assert h.node.config.gripper.jaw_initial_opening_m == 0.0
    # Feedback may lag by up to one period: that much travel, plus the DBC step.
    tol = speed * COMMAND_PERIOD_S + JAW_RES_M
    h.enable()
    h.run(1.0, OPEN_JAW)
    g = gripper(h)
    assert g.jaw_opening_m == pytest.approx(speed * 1.0, abs=tol)
    assert g.jaw_state == ActuatorState.OPENING
    h.run(1.5, OPEN_JAW)  # 2.5 s in all: past the full stroke (0.1 m at 0.05 m/s = 2 s)
    g = gripper(h)
    assert g.jaw_opening_m == pytest.approx(JAW_MAX_M, abs=JAW_RES_M)
    assert g.jaw_state == ActuatorState.OPEN


def test_tool_closes_in_its_stroke_time(harness):
    h = harness
    cfg = h.node.config.gripper
    assert cfg.tool_initial_opening == 1.0
    rate = 1.0 / cfg.tool_stroke_s
    tol = rate * COMMAND_PERIOD_S + TOOL_RES
    h.enable()
    h.run(1.0, CLOSE_TOOL)
    g = gripper(h)
    assert g.tool_opening == pytest.approx(1.0 - rate * 1.0, abs=tol)
    assert g.tool_state == ActuatorState.CLOSING
    h.run(cfg.tool_stroke_s - 1.0 - 0.05, CLOSE_TOOL)  # 50 ms short of the full stroke
    g = gripper(h)
    assert g.tool_opening == pytest.approx(rate * 0.05, abs=tol)
    assert g.tool_state == ActuatorState.CLOSING
    h.run(0.1, CLOSE_TOOL)
    g = gripper(h)
    assert g.tool_opening == 0.0
    assert g.tool_state == ActuatorState.CLOSED
    assert g.jaw_state == ActuatorState.CLOSED  # the jaw was never commanded


def test_watchdog_stops_the_jaw_where_it_is(harness):
    h = harness
    cfg = h.node.config
    speed = cfg.gripper.jaw_speed_m_s
    tol = speed * COMMAND_PERIOD_S + JAW_RES_M
    h.enable()
    streamed = 0.5
    h.run(streamed, OPEN_JAW)
    h.run(cfg.watchdog_timeout_s + 0.02)  # commands stop: the watchdog trips
    assert h.state == ControllerState.WATCHDOG
    g = gripper(h)
    # It opened while commanded and, at most, until the watchdog expired.
    assert speed * streamed - tol <= g.jaw_opening_m <= speed * (streamed + cfg.watchdog_timeout_s)
    h.run(0.5)
    later = gripper(h)
    assert later.jaw_opening_m == g.jaw_opening_m
    assert later.jaw_state == ActuatorState.STOPPED


def test_jaw_stop_command_holds_while_enabled(harness):
    h = harness
    h.enable()
    h.run(0.5, OPEN_JAW)
    h.run(0.02, MotionCommand(ZERO, jaw=ValveCommand.STOP))
    g = gripper(h)
    h.run(0.5, MotionCommand(ZERO, jaw=ValveCommand.STOP))
    later = gripper(h)
    assert h.state == ControllerState.ENABLED
    assert later.jaw_opening_m == g.jaw_opening_m > 0.0
    assert later.jaw_state == ActuatorState.STOPPED


def test_valve_commands_do_nothing_when_disabled(harness):
    h = harness
    h.run(h.node.config.boot_time_s + 0.05)
    assert h.state == ControllerState.DISABLED
    h.run(0.5, MotionCommand(ZERO, jaw=ValveCommand.OPEN, tool=ValveCommand.CLOSE))
    assert h.state == ControllerState.DISABLED
    g = gripper(h)
    assert (g.jaw_state, g.jaw_opening_m) == (ActuatorState.CLOSED, 0.0)
    assert (g.tool_state, g.tool_opening) == (ActuatorState.OPEN, 1.0)
