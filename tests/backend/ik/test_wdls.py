"""The CLIK step (paper eqs. 7-10): damping, weights, velocity scaling, error decrease."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from backend.ik import StepResult, WdlsConfig, WdlsSolver
from backend.ik.sampling import random_configuration

from .conftest import Q_HOME

SOLVE_TOL = 1e-9  # joint velocities from two factorizations of a well-conditioned system
LIMIT_TOL = 1e-12  # rad/s over a velocity limit, rounding only
DESCENT_DT_S = 1e-3
POSTURE_MARGIN_RAD = 0.1  # off the limits and the stretched elbow (sigma_min >= ~0.03)

seeds = st.integers(0, 2**32 - 1)


def pose_error(T_desired, T):
    """6-D error [m; rad] computed with scipy, independent of the solver's own."""
    rotation = Rotation.from_matrix(T_desired[:3, :3] @ T[:3, :3].T).as_rotvec()
    return np.concatenate([T_desired[:3, 3] - T[:3, 3], rotation])


def unscaled_solution(kin, q, T_desired, twist, result: StepResult, config: WdlsConfig):
    """The WDLS optimum from its definition: theta_dot minimises
    |J theta_dot - xdot|^2 + lambda^2 |W^(1/2) theta_dot|^2, i.e. the normal equations
    (J^T J + lambda^2 W) theta_dot = J^T xdot (unit length scale 1)."""
    J = kin.jacobian(q)
    gains = np.array([config.position_gain] * 3 + [config.orientation_gain] * 3)
    xdot = twist + gains * pose_error(T_desired, kin.fk(q))
    W = np.diag(result.weights)
    return np.linalg.solve(J.T @ J + result.damping**2 * W, J.T @ xdot)


def test_away_from_singularities_the_damping_is_exactly_zero(kin, solver):
    result = solver.step(Q_HOME, kin.fk(Q_HOME), np.zeros(6), np.zeros(6))
    assert result.sigma_min > solver.config.epsilon
    assert result.damping == 0.0
    assert result.scale == 1.0
    assert np.allclose(result.qdot, 0, atol=1e-12)  # already there, nothing to do


def test_sigma_min_is_the_smallest_singular_value_of_the_unit_scaled_jacobian(kin):
    q = np.radians([10, 40, -70, 20, 30, 50])
    for length in (1.0, 0.5, 2.0):
        solver = WdlsSolver(kin, WdlsConfig(length_scale_m=length))
        J = kin.jacobian(q)
        J[:3] /= length
        expected = np.linalg.svd(J, compute_uv=False).min()
        result = solver.step(q, kin.fk(q), np.zeros(6), None)
        assert result.sigma_min == pytest.approx(expected, rel=1e-9)


def test_the_stretched_elbow_is_a_singularity_and_is_damped(kin, solver):
    # q3 = 0 puts joints 2-4 on one line (see test_jacobian): sigma_min vanishes there,
    # and grows with the elbow angle.
    q = Q_HOME.copy()
    q[2] = 0.0
    at = solver.step(q, kin.fk(q), np.zeros(6), None)
    assert at.sigma_min < 1e-6
    assert at.damping == pytest.approx(solver.config.lambda_max, rel=1e-6)
    q[2] = -0.02
    near = solver.step(q, kin.fk(q), np.zeros(6), None)
    assert at.sigma_min < near.sigma_min < solver.config.epsilon
    assert 0.0 < near.damping < at.damping


@settings(max_examples=50)
@given(seeds)
def test_the_step_is_the_weighted_damped_least_squares_optimum(kin, solver, seed):
    rng = np.random.default_rng(seed)
    q = random_configuration(kin, rng, 0.0)
    T_desired = kin.fk(q + rng.normal(scale=0.02, size=6))
    twist = rng.normal(scale=0.02, size=6)
    previous = rng.uniform(-1, 1, 6) * kin.velocity_limits
    result = solver.step(q, T_desired, twist, previous)
    expected = unscaled_solution(kin, q, T_desired, twist, result, solver.config)
    assert np.allclose(result.qdot, result.scale * expected, atol=SOLVE_TOL, rtol=1e-7)


@settings(max_examples=100)
@given(seeds, st.floats(0.05, 3.0))
def test_scaled_output_respects_every_velocity_limit_and_keeps_its_direction(
    kin, solver, seed, reach_m
):
    rng = np.random.default_rng(seed)
    q = random_configuration(kin, rng, 0.0)
    T_desired = kin.fk(q).copy()
    T_desired[:3, 3] += rng.normal(size=3) * reach_m  # far targets force scaling
    twist = rng.normal(scale=reach_m, size=6)
    result = solver.step(q, T_desired, twist, np.zeros(6))
    assert np.all(np.abs(result.qdot) <= kin.velocity_limits + LIMIT_TOL)
    unscaled = unscaled_solution(kin, q, T_desired, twist, result, solver.config)
    ratios = np.abs(unscaled) / kin.velocity_limits
    assert result.scale == pytest.approx(min(1.0, 1.0 / ratios.max()), rel=1e-7)
    # Parallel: the same direction, only shorter.
    cosine = result.qdot @ unscaled / (np.linalg.norm(result.qdot) * np.linalg.norm(unscaled))
    assert cosine == pytest.approx(1.0, abs=1e-9)
    if result.scale < 1.0:
        assert np.max(np.abs(result.qdot) / kin.velocity_limits) == pytest.approx(1.0)


@settings(max_examples=150)
@given(seeds, st.floats(1e-3, 0.1), st.booleans())
def test_a_step_never_increases_the_task_error(kin, solver, seed, offset_rad, moving):
    rng = np.random.default_rng(seed)
    q = random_configuration(kin, rng, POSTURE_MARGIN_RAD)
    T_desired = kin.fk(q + rng.uniform(-offset_rad, offset_rad, 6))
    previous = rng.uniform(-1, 1, 6) * kin.velocity_limits if moving else np.zeros(6)
    before = np.linalg.norm(pose_error(T_desired, kin.fk(q)))
    result = solver.step(q, T_desired, np.zeros(6), previous)
    after = np.linalg.norm(pose_error(T_desired, kin.fk(q + DESCENT_DT_S * result.qdot)))
    assert after < before


def test_the_twist_is_followed_when_on_the_path(kin, solver):
    # On the path (zero error), unscaled and undamped: J qdot reproduces the twist.
    q = np.radians([15, 35, -80, 25, -20, 40])
    twist = np.array([0.02, -0.01, 0.015, 0.01, 0.02, -0.03])
    result = solver.step(q, kin.fk(q), twist, np.zeros(6))
    assert result.scale == 1.0 and result.damping == 0.0
    assert np.allclose(kin.jacobian(q) @ result.qdot, twist, atol=1e-12)


def test_the_error_is_position_then_rotation_vector(kin, solver):
    q = np.radians([5, 30, -60, 10, 10, 10])
    T = kin.fk(q)
    T_desired = T.copy()
    T_desired[:3, 3] += [0.01, -0.02, 0.03]
    T_desired[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.1]).as_matrix() @ T[:3, :3]
    result = solver.step(q, T_desired, np.zeros(6), None)
    assert np.allclose(result.error, [0.01, -0.02, 0.03, 0, 0, 0.1], atol=1e-12)


def test_joint_limit_weight_in_the_step(kin):
    solver = WdlsSolver(kin, WdlsConfig(use_velocity_weight=False))
    q = Q_HOME.copy()
    q[1] = kin.upper[1] - 0.05  # shoulder pitch 0.05 rad below its upper limit
    toward = np.zeros(6)
    toward[1] = +0.1
    weights_toward = solver.step(q, kin.fk(q), np.zeros(6), toward).weights
    weights_away = solver.step(q, kin.fk(q), np.zeros(6), -toward).weights
    assert weights_toward[1] > 10.0
    assert weights_away[1] == 1.0
    assert np.all(np.delete(weights_toward, 1) == 1.0)


def test_a_null_space_velocity_changes_nothing_when_undamped(kin, solver):
    # Six joints on a six-dimensional task: I - J_W+ J_W vanishes unless damped.
    q = np.radians([15, 35, -80, 25, -20, 40])
    T_desired = kin.fk(q + 0.01)
    plain = solver.step(q, T_desired, np.zeros(6), None)
    with_qdot0 = solver.step(q, T_desired, np.zeros(6), None, qdot0=np.full(6, 0.1))
    assert np.allclose(plain.qdot, with_qdot0.qdot, atol=1e-12)
    q[2] = -0.005  # damped near the stretched elbow: now it shows
    plain = solver.step(q, T_desired, np.zeros(6), None)
    with_qdot0 = solver.step(q, T_desired, np.zeros(6), None, qdot0=np.full(6, 0.1))
    assert plain.damping > 0
    assert not np.allclose(plain.qdot, with_qdot0.qdot, atol=1e-6)


@pytest.mark.parametrize("where", ["q", "T", "twist", "previous"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_input_stops_instead_of_raising(kin, solver, where, bad):
    args = {
        "q": Q_HOME.copy(),
        "T": kin.fk(Q_HOME),
        "twist": np.zeros(6),
        "previous": np.zeros(6),
    }
    args[where].flat[2] = bad
    result = solver.step(args["q"], args["T"], args["twist"], args["previous"])
    assert np.array_equal(result.qdot, np.zeros(6))
    assert result.scale == 0.0
    assert np.isnan(result.error).all()


def test_config_is_validated():
    with pytest.raises(ValueError, match="epsilon"):
        WdlsConfig(epsilon=0.0)
    with pytest.raises(ValueError, match="position_gain"):
        WdlsConfig(position_gain=-1.0)
