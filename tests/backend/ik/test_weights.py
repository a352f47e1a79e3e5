"""The WDLS weights (W_PL, W_VL) and the variable damping, against their definitions."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from backend.ik import weights as wt

LOWER, UPPER = -1.0, 2.0  # rad: an asymmetric range, so mid-range is not 0
FD_STEP_RAD = 1e-7
FD_REL_TOL = 1e-5


def H(q, lower=LOWER, upper=UPPER):
    """Chan & Dubey's performance criterion for one joint."""
    return (upper - lower) ** 2 / (4 * (upper - q) * (q - lower))


inside = st.floats(LOWER + 0.01, UPPER - 0.01)


@given(inside)
def test_limit_gradient_is_the_derivative_of_H(q):
    numeric = (H(q + FD_STEP_RAD) - H(q - FD_STEP_RAD)) / (2 * FD_STEP_RAD)
    assert wt.joint_limit_gradient(q, LOWER, UPPER) == pytest.approx(
        numeric, rel=FD_REL_TOL, abs=1e-6
    )


@given(inside, st.floats(0.001, 1.0))
def test_limit_weight_is_one_moving_away_and_one_plus_gradient_moving_toward(q, speed):
    grad = wt.joint_limit_gradient(q, LOWER, UPPER)
    toward = math.copysign(speed, grad)
    assert wt.joint_limit_weight(q, -toward, LOWER, UPPER) == 1.0
    assert wt.joint_limit_weight(q, toward, LOWER, UPPER) == pytest.approx(1 + abs(grad))
    assert wt.joint_limit_weight(q, 0.0, LOWER, UPPER) == 1.0  # at rest


def test_limit_weight_grows_toward_each_limit():
    near_upper = [UPPER - d for d in (1.0, 0.3, 0.1, 0.01)]
    weights = [wt.joint_limit_weight(q, +0.1, LOWER, UPPER) for q in near_upper]
    assert weights[0] > 1.0
    assert all(b > a for a, b in itertools.pairwise(weights))
    assert weights[-1] > 1e3
    near_lower = [LOWER + d for d in (1.0, 0.3, 0.1, 0.01)]
    weights = [wt.joint_limit_weight(q, -0.1, LOWER, UPPER) for q in near_lower]
    assert all(b > a for a, b in itertools.pairwise(weights))
    # Near the upper limit but moving down, away from it: no cost.
    assert wt.joint_limit_weight(UPPER - 0.01, -0.1, LOWER, UPPER) == 1.0


def test_limit_weight_at_and_past_a_limit_is_capped_not_infinite():
    for q in (UPPER, UPPER + 0.5):
        w = wt.joint_limit_weight(q, +0.1, LOWER, UPPER)
        assert math.isfinite(w) and w >= 1e6
        assert wt.joint_limit_weight(q, -0.1, LOWER, UPPER) == 1.0  # coming back in


def test_a_continuous_joint_is_never_weighted_for_limits():
    assert wt.joint_limit_weight(1e6, 1.0, -math.inf, math.inf) == 1.0
    assert wt.joint_limit_gradient(3.0, -math.inf, math.inf) == 0.0


@given(st.floats(0.0, 0.95), st.floats(0.1, 2.0))
def test_velocity_weight_formula(rho, vmax):
    expected = 1 + (rho / (1 - rho)) ** 2
    for qdot in (rho * vmax, -rho * vmax):
        assert wt.velocity_weight(qdot, vmax) == pytest.approx(expected, rel=1e-12)


def test_velocity_weight_saturates_and_ignores_unlimited_joints():
    assert wt.velocity_weight(0.0, 1.0) == 1.0
    assert wt.velocity_weight(0.5, 1.0) == pytest.approx(2.0)
    assert wt.velocity_weight(5.0, 1.0) == pytest.approx(1 + (0.95 / 0.05) ** 2)
    assert wt.velocity_weight(5.0, math.inf) == 1.0


def test_joint_weights_multiply_both_and_honour_the_switches():
    args = ([UPPER - 0.1], [0.5], [LOWER], [UPPER], [1.0])
    both = wt.joint_weights(*args)[0]
    limit_only = wt.joint_weights(*args, use_velocity_weight=False)[0]
    speed_only = wt.joint_weights(*args, use_joint_limit_weight=False)[0]
    assert both == pytest.approx(limit_only * speed_only)
    assert limit_only > 1 and speed_only == pytest.approx(2.0)
    assert wt.joint_weights(*args, use_joint_limit_weight=False, use_velocity_weight=False)[0] == 1


@given(st.floats(0.0, 1.0), st.floats(0.01, 0.1), st.floats(0.01, 0.2))
def test_damping_is_zero_above_epsilon_and_fades_in_below(sigma, epsilon, lambda_max):
    lam = wt.damping(sigma, epsilon, lambda_max)
    if sigma >= epsilon:
        assert lam == 0.0
    else:
        assert lam**2 == pytest.approx(lambda_max**2 * (1 - (sigma / epsilon) ** 2))
    assert wt.damping(0.0, epsilon, lambda_max) == lambda_max


@given(st.integers(0, 2**32 - 1))
def test_smallest_singular_value_matches_numpy_svd(seed):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(6, 6)) * rng.uniform(0.01, 2.0, size=6)
    assert wt.smallest_singular_value(J) == pytest.approx(
        np.linalg.svd(J, compute_uv=False).min(), rel=1e-6, abs=1e-7
    )


def test_unit_scaling_divides_the_linear_rows_only():
    J = np.arange(36.0).reshape(6, 6)
    scaled = wt.unit_scaled(J, 2.0)
    assert np.array_equal(scaled[:3], J[:3] / 2) and np.array_equal(scaled[3:], J[3:])
