"""The Cartesian quintic: boundary values, speed profile, duration rule, derivatives, SLERP."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from backend.planning import CartesianQuintic, quintic_scaling

EXACT = 1e-12
BOUNDARY_TOL = 1e-9
FD_STEP_S = 1e-6
FD_TOL = 1e-6  # central differences with FD_STEP_S, relative to the largest value
FD_FLOOR = 1e-9  # absolute, for values that vanish (the acceleration at mid-path)
PEAK_SPEED_RATIO = 1.875  # 30/16: ds/dtau of the quintic at tau = 0.5
SPEED_SAMPLES = 4001
ROTATION_TOL = 1e-10


def pose(position, rotvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = position
    return T


vectors = st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3)
rotvecs = st.lists(st.floats(-1.7, 1.7), min_size=3, max_size=3)  # |rotvec| < pi
poses = st.builds(pose, vectors, rotvecs)
speeds = st.floats(0.01, 1.0)


@given(st.floats(0.0, 1.0))
def test_scaling_derivatives_are_the_finite_differences(tau):
    h = 1e-6
    s, ds, d2s = quintic_scaling(tau)
    assert s == pytest.approx(10 * tau**3 - 15 * tau**4 + 6 * tau**5, abs=EXACT)
    lo, hi = max(0.0, tau - h), min(1.0, tau + h)
    s_lo, ds_lo, _ = quintic_scaling(lo)
    s_hi, ds_hi, _ = quintic_scaling(hi)
    assert ds == pytest.approx((s_hi - s_lo) / (hi - lo), abs=1e-5)
    assert d2s == pytest.approx((ds_hi - ds_lo) / (hi - lo), abs=1e-4)


def test_scaling_at_and_beyond_the_ends():
    np.testing.assert_allclose(quintic_scaling(0.0), (0, 0, 0), atol=EXACT)
    np.testing.assert_allclose(quintic_scaling(1.0), (1, 0, 0), atol=EXACT)
    np.testing.assert_allclose(quintic_scaling(-0.5), (0, 0, 0), atol=EXACT)
    np.testing.assert_allclose(quintic_scaling(1.5), (1, 0, 0), atol=EXACT)
    s, _, _ = quintic_scaling(np.linspace(0.0, 1.0, 101))
    assert np.all(np.diff(s) >= 0.0)


@settings(max_examples=100, deadline=None)
@given(poses, poses, speeds, speeds)
def test_boundary_conditions(start, goal, v_avg, w_avg):
    path = CartesianQuintic.plan(start, goal, v_avg, w_avg)
    first, last = path.sample(0.0), path.sample(path.duration)
    np.testing.assert_allclose(first.pose, start, atol=BOUNDARY_TOL)
    np.testing.assert_allclose(last.pose, goal, atol=BOUNDARY_TOL)
    for sample in (first, last, path.sample(-1.0), path.sample(path.duration + 1.0)):
        np.testing.assert_allclose(sample.twist, np.zeros(6), atol=EXACT)
        np.testing.assert_allclose(sample.acceleration, np.zeros(6), atol=EXACT)
    assert path.sample(-1.0).t == 0.0 and path.sample(path.duration + 1.0).t == path.duration
    np.testing.assert_array_equal(path.start, start)
    np.testing.assert_array_equal(path.goal, goal)


def test_peak_linear_speed_is_1_875_times_the_average():
    start, goal = pose([0.5, 0.2, 0.1], [0, 0, 0]), pose([1.1, -0.6, -0.3], [0, 0, 0])
    path = CartesianQuintic.plan(start, goal, 0.1, 0.5)
    times = np.linspace(0.0, path.duration, SPEED_SAMPLES)
    positions = np.array([path.sample(t).pose[:3, 3] for t in times])
    speeds = np.linalg.norm(np.diff(positions, axis=0), axis=1) / np.diff(times)
    average = np.linalg.norm(goal[:3, 3] - start[:3, 3]) / path.duration
    assert speeds.max() == pytest.approx(PEAK_SPEED_RATIO * average, rel=1e-6)
    # Straight line: every sample lies on the segment.
    direction = (goal[:3, 3] - start[:3, 3]) / np.linalg.norm(goal[:3, 3] - start[:3, 3])
    offsets = positions - start[:3, 3]
    off_line = offsets - np.outer(offsets @ direction, direction)
    assert np.abs(off_line).max() < EXACT


def test_duration_is_the_component_wise_max_over_v_avg():
    start, goal = pose([0, 0, 0], [0, 0, 0]), pose([0.3, -0.5, 0.1], [0, 0, 0])
    assert CartesianQuintic.plan(start, goal, 0.1, 0.5).duration == pytest.approx(5.0)


def test_a_pure_rotation_takes_its_angle_over_w_avg():
    start, goal = pose([1, 0, 0], [0, 0, 0]), pose([1, 0, 0], [0, math.pi / 2, 0])
    path = CartesianQuintic.plan(start, goal, 0.1, 0.5)
    assert path.duration == pytest.approx(math.pi)
    assert np.allclose([path.sample(t).pose[:3, 3] for t in (0.3, 1.5)], [1, 0, 0])


def test_the_larger_of_the_bounds_and_the_minimum_wins():
    start = pose([0, 0, 0], [0, 0, 0])
    mixed = pose([0.05, 0, 0], [0, 0, 1.0])  # 0.5 s linear, 2 s rotational
    assert CartesianQuintic.plan(start, mixed, 0.1, 0.5).duration == pytest.approx(2.0)
    tiny = pose([0.001, 0, 0], [0, 0, 0])
    assert CartesianQuintic.plan(start, tiny, 0.1, 0.5, min_duration_s=0.7).duration == 0.7


@pytest.mark.parametrize("fraction", [0.2, 0.5, 0.73])
def test_twist_and_acceleration_are_the_finite_differences(fraction):
    start = pose([0.4, 0.3, -0.2], [0.3, -0.2, 0.5])
    goal = pose([1.2, -0.4, -0.6], [-0.8, 0.9, 0.1])
    path = CartesianQuintic.plan(start, goal, 0.2, 0.4)
    t = fraction * path.duration
    before, now, after = (path.sample(t + k * FD_STEP_S) for k in (-1, 0, 1))
    velocity = (after.pose[:3, 3] - before.pose[:3, 3]) / (2 * FD_STEP_S)
    # Base-frame angular velocity: R(t + h) R(t - h)^T = exp([omega] 2h).
    relative = after.pose[:3, :3] @ before.pose[:3, :3].T
    omega = Rotation.from_matrix(relative).as_rotvec() / (2 * FD_STEP_S)
    scale = np.abs(now.twist).max()
    np.testing.assert_allclose(
        now.twist, np.concatenate([velocity, omega]), atol=FD_TOL * scale + FD_FLOOR
    )
    acceleration = (after.twist - before.twist) / (2 * FD_STEP_S)
    scale = np.abs(now.acceleration).max()
    np.testing.assert_allclose(now.acceleration, acceleration, atol=FD_TOL * scale + FD_FLOOR)


@pytest.mark.parametrize("tau", [0.5, 0.3])
def test_orientation_is_scipy_slerp(tau):
    start = pose([0, 0, 0], [0.3, -0.2, 0.5])
    goal = pose([0.5, 0, 0], [-0.8, 0.9, 0.1])
    path = CartesianQuintic.plan(start, goal, 0.2, 0.4)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ends = Rotation.from_matrix([start[:3, :3], goal[:3, :3]])
    expected = Slerp([0.0, 1.0], ends)(s).as_matrix()
    np.testing.assert_allclose(
        path.sample(tau * path.duration).pose[:3, :3], expected, atol=ROTATION_TOL
    )


def test_samples_cover_the_path_at_dt():
    path = CartesianQuintic.plan(pose([0, 0, 0], [0, 0, 0]), pose([0.3, 0, 0], [0, 0, 0]), 0.1, 0.5)
    samples = path.samples(0.01)
    times = [s.t for s in samples]
    assert times[0] == 0.0 and times[-1] == path.duration
    assert len(times) == round(path.duration / 0.01) + 1
    np.testing.assert_allclose(np.diff(times), 0.01, atol=EXACT)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        ((np.eye(4), np.eye(4), 0.0, 0.5), "v_avg_m_s must be a finite speed > 0"),
        ((np.eye(4), np.eye(4), 0.1, math.nan), "w_avg_rad_s must be a finite speed > 0"),
        ((np.eye(4), np.diag([2.0, 1, 1, 1]), 0.1, 0.5), "T_goal's rotation must be orthonormal"),
        ((np.eye(3), np.eye(4), 0.1, 0.5), "T_start must be a finite 4x4"),
    ],
)
def test_bad_inputs_are_refused(args, words):
    with pytest.raises(ValueError, match=words):
        CartesianQuintic.plan(*args)
