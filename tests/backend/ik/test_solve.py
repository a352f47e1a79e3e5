"""The position-level solve: FK(IK(x)) = x, limits, and failures that come back as results."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from backend.ik import IkOutcome, IkResult
from backend.ik.sampling import random_configuration, random_reachable_pose

from .conftest import Q_HOME

POSITION_TOL_M = 1e-3
ROTATION_TOL_RAD = math.radians(0.1)
SAMPLE_MARGIN_RAD = 0.05  # goals from postures this far inside the limits
SUCCESS_SAMPLES = 200
LIMIT_TOL_RAD = 1e-12


def residuals(kin, q, T_goal):
    """Position (m) and rotation (rad) residuals checked with scipy, not the solver."""
    T = kin.fk(q)
    rotation = Rotation.from_matrix(T_goal[:3, :3] @ T[:3, :3].T).magnitude()
    return np.linalg.norm(T[:3, 3] - T_goal[:3, 3]), rotation


def joint_strategy(kin, k):
    if kin.continuous[k]:
        return st.floats(-math.pi, math.pi)
    return st.floats(kin.lower[k] + SAMPLE_MARGIN_RAD, kin.upper[k] - SAMPLE_MARGIN_RAD)


def postures(kin):
    return st.tuples(*(joint_strategy(kin, k) for k in range(kin.n))).map(np.array)


def assert_within_limits(kin, q, margin=0.0):
    limited = ~kin.continuous
    assert np.all(q[limited] >= kin.lower[limited] + margin - LIMIT_TOL_RAD)
    assert np.all(q[limited] <= kin.upper[limited] - margin + LIMIT_TOL_RAD)


def test_fk_of_ik_is_the_goal_for_random_postures(kin, solver):
    @settings(max_examples=60, deadline=None)
    @given(postures(kin))
    def check(q_true):
        T_goal = kin.fk(q_true)
        result = solver.solve(T_goal, Q_HOME)
        assert result.success, result.reason
        assert result.reason == "converged" and result.outcome == IkOutcome.CONVERGED
        position, rotation = residuals(kin, result.q, T_goal)
        assert position <= POSITION_TOL_M and rotation <= ROTATION_TOL_RAD
        assert result.position_residual_m == pytest.approx(position, abs=1e-12)
        assert result.rotation_residual_rad == pytest.approx(rotation, abs=1e-9)
        assert_within_limits(kin, result.q)

    check()


def test_every_one_of_200_random_reachable_poses_is_solved_from_home(kin, solver):
    rng = np.random.default_rng(2024)
    failures = []
    for _ in range(SUCCESS_SAMPLES):
        T_goal = random_reachable_pose(kin, rng, SAMPLE_MARGIN_RAD)
        result = solver.solve(T_goal, Q_HOME)
        position, rotation = residuals(kin, result.q, T_goal)
        if not (result.success and position <= POSITION_TOL_M and rotation <= ROTATION_TOL_RAD):
            failures.append(result.reason)
    assert failures == []


def test_goals_at_the_stretched_elbow_hanging_down_are_solved(kin, solver):
    # The hardest corner: elbow 0.3-3 deg from straight (its limit and a singularity) with
    # the shoulder pitch 3-6 deg below its limit. Undamped Newton creeps here and a clamped
    # shoulder keeps pushing; the damping fade and floor of WdlsConfig are for this.
    rng = np.random.default_rng(11)
    failures = []
    for _ in range(40):
        q = random_configuration(kin, rng, SAMPLE_MARGIN_RAD)
        q[1] = kin.upper[1] - rng.uniform(0.05, 0.1)
        q[2] = -rng.uniform(0.005, 0.05)
        T_goal = kin.fk(q)
        result = solver.solve(T_goal, Q_HOME)
        position, rotation = residuals(kin, result.q, T_goal)
        if not (result.success and position <= POSITION_TOL_M and rotation <= ROTATION_TOL_RAD):
            failures.append((np.degrees(q).round(1).tolist(), result.reason))
    assert failures == []


def test_from_the_answer_it_takes_no_iteration(kin, solver):
    q = np.radians([10, 30, -50, 20, 10, 30])
    result = solver.solve(kin.fk(q), q)
    assert result.success and result.iterations == 0
    assert np.array_equal(result.q, q)


def test_the_margin_keeps_the_solution_off_the_limits(kin, solver):
    margin = 0.1
    rng = np.random.default_rng(7)
    for _ in range(20):
        q_true = random_configuration(kin, rng, margin)
        result = solver.solve(kin.fk(q_true), Q_HOME, limit_margin_rad=margin)
        assert result.success, result.reason
        assert_within_limits(kin, result.q, margin)


def test_a_goal_needing_a_joint_past_its_limit_fails_naming_the_joint(kin, solver):
    # Azimuth 90 deg, 1.5 m out, level: joint 1 stops at 60 deg, which leaves the goal
    # 1.5 sin(30 deg) = 0.75 m off the arm's plane, and the wrist yaw only swings the last
    # 0.30 m sideways. The solver should say the shoulder is the joint that ran out.
    T_goal = np.eye(4)
    T_goal[:3, 3] = [0.0, 1.5, 0.0]
    result = solver.solve(T_goal, Q_HOME)
    assert not result.success
    assert result.reason.startswith("joint 1 (shoulder_azimuth) held at its upper limit")
    assert result.outcome == IkOutcome.AT_LIMIT
    assert result.q[0] == pytest.approx(kin.upper[0], abs=LIMIT_TOL_RAD)
    assert_within_limits(kin, result.q)
    assert result.position_residual_m > 0.75 - 0.30


def test_the_continuous_joint_comes_back_within_half_a_turn_of_the_seed(kin, solver):
    seed = Q_HOME.copy()
    seed[5] = 4 * math.pi + 0.3  # a roll wound up several turns
    q_true = np.radians([10, 30, -50, 20, 10, 0])
    q_true[5] = 0.3 + math.pi  # the same as the seed's roll, half a turn on
    result = solver.solve(kin.fk(q_true), seed)
    assert result.success, result.reason
    assert abs(result.q[5] - seed[5]) <= math.pi + 1e-9


@pytest.mark.parametrize("distance_m", [2.2, 3.0, 100.0])
def test_unreachable_goals_fail_naming_the_reach(kin, solver, distance_m):
    T_goal = np.eye(4)
    T_goal[:3, 3] = [0.0, distance_m, 0.0]
    result = solver.solve(T_goal, Q_HOME)
    assert isinstance(result, IkResult)
    assert not result.success
    assert "out of reach" in result.reason and "reach 2.05 m" in result.reason
    assert result.outcome == IkOutcome.OUT_OF_REACH
    assert f"{distance_m:.2f} m from the shoulder" in result.reason
    assert np.array_equal(result.q, Q_HOME)


def test_a_goal_inside_the_sphere_but_behind_the_arm_fails_without_raising(kin, solver):
    T_goal = np.eye(4)
    T_goal[:3, 3] = [-1.2, 0.0, 0.3]  # behind the base: azimuth limits are +-60 deg
    result = solver.solve(T_goal, Q_HOME)
    assert not result.success and result.reason
    assert math.isfinite(result.position_residual_m)
    assert_within_limits(kin, result.q)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_goal_or_seed_fails_without_raising(kin, solver, bad):
    T_goal = kin.fk(Q_HOME)
    T_goal[1, 3] = bad
    result = solver.solve(T_goal, Q_HOME)
    assert not result.success and "T_goal contains NaN or inf" in result.reason
    seed = Q_HOME.copy()
    seed[3] = bad
    result = solver.solve(kin.fk(Q_HOME), seed)
    assert not result.success and "q_seed contains NaN or inf" in result.reason


@pytest.mark.parametrize(
    ("T_goal", "q_seed", "kwargs", "message"),
    [
        (np.eye(3), Q_HOME, {}, "4x4"),
        (np.eye(4), np.zeros(5), {}, "6 joint angles"),
        ("not a pose", Q_HOME, {}, "numeric"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), Q_HOME, {}, "rigid"),
        (2 * np.eye(4), Q_HOME, {}, "rigid"),
        (np.eye(4), Q_HOME, {"position_tolerance_m": 0.0}, "position_tolerance_m"),
        (np.eye(4), Q_HOME, {"max_iterations": 0}, "max_iterations"),
        (np.eye(4), Q_HOME, {"limit_margin_rad": -0.1}, "limit_margin_rad"),
        (np.eye(4), Q_HOME, {"limit_margin_rad": 2.0}, "no range for joint 1"),
    ],
)
def test_bad_input_fails_with_a_message(solver, T_goal, q_seed, kwargs, message):
    result = solver.solve(T_goal, q_seed, **kwargs)
    assert not result.success
    assert message in result.reason
    assert result.q.shape == (6,)


def test_iteration_budget_is_respected(kin, solver):
    T_goal = kin.fk(np.radians([40, 60, -100, -30, 50, 150]))
    result = solver.solve(T_goal, Q_HOME, max_iterations=1)
    assert not result.success
    assert "did not converge in 1 iterations" in result.reason or "held at" in result.reason
