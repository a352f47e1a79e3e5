"""The geometric Jacobian against central finite differences of fk, and the rotation error."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from backend.kinematics import axis_angle_error

FD_STEP_RAD = 1e-6
FD_TOL = 1e-7  # central differences: O(h^2) truncation ~1e-12 plus rounding ~eps/h ~1e-10
ROTVEC_TOL = 1e-9
NEAR_PI_TOL = 1e-7  # near pi the axis is found from a symmetric part: a bit less precise

configurations = st.lists(st.floats(-math.pi, math.pi), min_size=6, max_size=6)
unit_vectors = (
    st.lists(st.floats(-1, 1), min_size=3, max_size=3)
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: v / np.linalg.norm(v))
)


def finite_difference_jacobian(kin, q, h=FD_STEP_RAD):
    """Columns from fk alone: position by central difference, rotation as the rotation
    vector of R(q + h) R(q - h)^T over 2h (scipy's, not the code's own log map)."""
    J = np.zeros((6, kin.n))
    for i in range(kin.n):
        dq = np.zeros(kin.n)
        dq[i] = h
        plus, minus = kin.fk(q + dq), kin.fk(q - dq)
        J[:3, i] = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
        delta = Rotation.from_matrix(plus[:3, :3] @ minus[:3, :3].T)
        J[3:, i] = delta.as_rotvec() / (2 * h)
    return J


@given(configurations)
def test_jacobian_matches_finite_differences(kin, q):
    q = np.array(q)
    assert np.allclose(kin.jacobian(q), finite_difference_jacobian(kin, q), atol=FD_TOL, rtol=0)


def test_jacobian_at_zero_by_hand(kin):
    # Stretched along x, TCP at 2.05 m: joint 1 (z) moves the TCP along +y at 2.05 m/s per
    # rad; the pitch joints (y) move it along -z by their distance to the TCP.
    J = kin.jacobian(np.zeros(6))
    distances = [2.05, 1.90, 1.10, 0.40, 0.30, 0.0]
    assert J[:3, 0] == pytest.approx([0, distances[0], 0], abs=1e-12)
    for i in (1, 2, 3):
        assert J[:3, i] == pytest.approx([0, 0, -distances[i]], abs=1e-12)
        assert J[3:, i] == pytest.approx([0, 1, 0], abs=1e-12)
    assert J[:3, 4] == pytest.approx([0, distances[4], 0], abs=1e-12)
    assert J[3:, 5] == pytest.approx([1, 0, 0], abs=1e-12)
    assert J[:3, 5] == pytest.approx([0, 0, 0], abs=1e-12)


def test_the_stretched_elbow_is_singular_whatever_the_other_joints(kin):
    # q3 = 0: joints 2, 3 and 4 are parallel y axes with collinear origins, so
    # 0.7 (J2 - J3) = 0.8 (J3 - J4): rank 5 whatever q1, q2, q4, q5, q6.
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-1, 1, 6)
        q[2] = 0.0
        assert np.linalg.svd(kin.jacobian(q), compute_uv=False).min() < 1e-12


@settings(max_examples=200)
@given(unit_vectors, st.floats(0.0, math.pi - 1e-3), unit_vectors, st.floats(0, math.pi))
def test_axis_angle_error_is_scipys_rotation_vector(axis, angle, other_axis, other_angle):
    R_actual = Rotation.from_rotvec(other_axis * other_angle)
    R_desired = Rotation.from_rotvec(axis * angle) * R_actual
    got = axis_angle_error(R_desired.as_matrix(), R_actual.as_matrix())
    assert np.allclose(got, axis * angle, atol=ROTVEC_TOL)


@settings(max_examples=200)
@given(unit_vectors, st.floats(math.pi - 1e-3, math.pi))
def test_axis_angle_error_near_pi_is_a_rotation_vector_of_the_difference(axis, angle):
    R = Rotation.from_rotvec(axis * angle).as_matrix()
    got = axis_angle_error(R, np.eye(3))
    # Either sign of the axis is right at exactly pi; below pi it must be +axis.
    assert np.linalg.norm(got) == pytest.approx(angle, abs=NEAR_PI_TOL)
    residual = Rotation.from_rotvec(got).inv() * Rotation.from_matrix(R)
    assert residual.magnitude() < NEAR_PI_TOL
    if angle < math.pi - 1e-6:
        assert np.dot(got, axis) > 0


@pytest.mark.parametrize(
    "R", [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
)
def test_axis_angle_error_of_exact_half_turns(R):
    got = axis_angle_error(R, np.eye(3))
    assert np.linalg.norm(got) == pytest.approx(math.pi, abs=1e-12)
    assert np.allclose(Rotation.from_rotvec(got).as_matrix(), R, atol=1e-12)


def test_axis_angle_error_of_tiny_rotations_keeps_its_digits():
    rotvec = np.array([3e-9, -1e-9, 2e-9])
    R = Rotation.from_rotvec(rotvec).as_matrix()
    assert np.allclose(axis_angle_error(R, np.eye(3)), rotvec, rtol=1e-6, atol=1e-18)
    assert np.array_equal(axis_angle_error(np.eye(3), np.eye(3)), np.zeros(3))


def test_axis_angle_error_takes_4x4_poses(kin):
    q = np.radians([10, 20, -30, 40, 50, 60])
    T = kin.fk(q)
    assert np.allclose(axis_angle_error(T, T), 0, atol=1e-15)
