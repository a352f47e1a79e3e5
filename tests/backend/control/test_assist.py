"""The assistance chain in the loop: taps -> estimate -> eq. 6 goal -> checked quintic
-> motion, and every way an operator can end or misuse it."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from backend.assist import check_path
from backend.config import BackendConfig, PlannerConfig
from backend.control.faults import FaultCode
from backend.control.supervisor import Activity, Mode
from backend.errors import NotReady, Unreachable, WrongMode
from backend.kinematics import axis_angle_error
from backend.planning import CartesianQuintic
from backend.vision import Taps
from emulator.config import EmulatorConfig
from rig.scenes import DEFAULT_OBJECT, as_taps, ideal_taps

GOAL_POSITION_TOLERANCE_M = 0.002
GOAL_ROTATION_TOLERANCE_DEG = 0.5
STILL_RAD = 1e-4


def taps(cameras) -> Taps:
    raw = ideal_taps(cameras, DEFAULT_OBJECT)
    return as_taps(raw)


def planned(loop, holding_tool=False):
    backend = loop.backend
    backend.set_mode(Mode.ASSIST)
    target = backend.target(backend.estimate(taps(backend.cameras)), holding_tool)
    return target, backend.plan(target)


def eq6_goal(offset_m: float) -> np.ndarray:
    goal = DEFAULT_OBJECT.copy()
    goal[:3, 3] -= offset_m * DEFAULT_OBJECT[:3, 0]
    return goal


def test_assisted_motion_ends_on_the_eq6_goal(loop):
    loop.enable()
    _, plan = planned(loop)
    loop.backend.go()
    assert loop.run(plan.duration_s + 10, lambda lp: lp.backend.activity == Activity.HOLD)
    assert loop.backend.fault is None
    goal = eq6_goal(loop.backend.config.assist.approach_offset_mm / 1000)
    tcp = loop.backend.kinematics.fk(loop.q_true)  # the emulator's true joint angles
    assert np.linalg.norm(tcp[:3, 3] - goal[:3, 3]) < GOAL_POSITION_TOLERANCE_M
    rotation = math.degrees(np.linalg.norm(axis_angle_error(goal[:3, :3], tcp[:3, :3])))
    assert rotation < GOAL_ROTATION_TOLERANCE_DEG
    assert not loop.node.plant.at_min.any() and not loop.node.plant.at_max.any()


def test_holding_the_tool_backs_off_by_the_tool_length_too(loop):
    loop.enable()
    backend = loop.backend
    target = backend.target(backend.estimate(taps(backend.cameras)), holding_tool=True)
    assist = backend.config.assist
    expected = eq6_goal((assist.approach_offset_mm + assist.tool_length_mm) / 1000)
    assert np.allclose(target.goal[:3, 3], expected[:3, 3], atol=1e-6)


def test_stop_mid_motion_halts_and_clears_the_plan(loop):
    loop.enable()
    _, plan = planned(loop)
    loop.backend.go()
    loop.run(0.4 * plan.duration_s)
    loop.backend.stop()
    loop.run(0.5)
    assert not loop.node.plant.v.any(), "the arm is still moving 0.5 s after stop"
    rest = loop.q_true
    loop.run(2.0)
    assert np.allclose(loop.q_true, rest, atol=STILL_RAD)
    with pytest.raises(NotReady, match="no pending plan"):
        loop.backend.go()


@pytest.mark.parametrize("switch", ["mode", "tool"])
def test_a_switch_mid_motion_ends_it(loop, switch):
    loop.enable()
    _, plan = planned(loop)
    loop.backend.go()
    loop.run(0.3 * plan.duration_s)
    if switch == "mode":
        loop.backend.set_mode(Mode.TELEOP)
    else:
        loop.backend.set_tool_possession(True)
    assert loop.backend.activity == Activity.HOLD
    loop.run(0.5)
    rest = loop.q_true
    loop.run(1.5)
    assert np.allclose(loop.q_true, rest, atol=STILL_RAD)


def test_go_is_refused_without_a_plan_in_the_wrong_mode_or_after_the_arm_moved(loop):
    loop.enable()
    with pytest.raises(NotReady, match="no pending plan"):
        loop.backend.go()
    with pytest.raises(WrongMode, match="planning needs mode 'assist'"):
        loop.backend.plan(None)
    planned(loop)
    loop.backend.set_mode(Mode.TELEOP)  # a switch clears the plan
    with pytest.raises(NotReady, match="no pending plan"):
        loop.backend.go()
    # Plan, then jog the arm away before Go: the plan no longer starts where the arm is.
    planned(loop)
    plan = loop.backend.supervisor.pending_plan
    loop.backend.supervisor.mode = Mode.TELEOP  # jog without clearing, to test the guard
    for _ in range(20):
        loop.backend.teleop((0.1, 0, 0, 0, 0, 0))
        loop.run(0.05)
    loop.backend.supervisor.mode = Mode.ASSIST
    loop.run(0.5)
    loop.backend.supervisor.pending_plan = plan
    with pytest.raises(NotReady, match="the arm moved"):
        loop.backend.go()


def test_unreachable_goal_is_refused_and_changes_nothing(loop):
    loop.enable()
    target, _ = planned(loop)
    far = target.goal.copy()
    far[:3, 3] = [2.9, 0.0, -0.4]
    q0 = loop.q_true
    loop.backend.supervisor.pending_plan = None
    with pytest.raises(Unreachable, match="goal unreachable"):
        loop.backend.plan(dataclasses.replace(target, goal=far))
    assert loop.backend.supervisor.pending_plan is None
    loop.run(0.5)
    assert np.allclose(loop.q_true, q0, atol=STILL_RAD)


def test_a_path_too_fast_for_a_joint_is_refused_by_the_check_and_stretched_by_the_planner(
    make_loop,
):
    fast = PlannerConfig(average_speed_m_s=0.5, average_rate_deg_s=60, min_duration_s=0.1)
    loop = make_loop(backend=BackendConfig(planner=fast))
    loop.enable()
    backend = loop.backend
    backend.set_mode(Mode.ASSIST)
    target = backend.target(backend.estimate(taps(backend.cameras)), False)
    q = loop.backend.state.q
    naive = CartesianQuintic.plan(backend.kinematics.fk(q), target.goal, 0.5, math.radians(60), 0.1)
    check = check_path(
        naive,
        q,
        backend.solver,
        backend.kinematics,
        backend.limits.soft_lower,
        backend.limits.soft_upper,
        fast,
    )
    assert not check.ok and check.speed_ratio > 1
    assert re.search(r"joint \d \(\w+\) would need .* deg/s", check.reason)
    plan = backend.plan(target)  # v-bar is a limit: the planner slows the path down
    assert plan.check.ok and plan.duration_s > naive.duration


def test_a_stuck_joint_aborts_the_motion_on_tracking_error(make_loop):
    loop = make_loop(emulator=EmulatorConfig(faults=["stuck=2@1.0"]))
    loop.enable()
    _, plan = planned(loop)
    loop.backend.go()
    assert loop.run(plan.duration_s, lambda lp: lp.backend.fault is not None)
    assert loop.backend.fault.code == FaultCode.TRACKING_ERROR
    assert loop.backend.fault.code == FaultCode.TRACKING_ERROR
    assert loop.run(1.0, lambda lp: not lp.node.plant.v.any())
