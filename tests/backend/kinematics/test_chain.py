"""Forward kinematics and the chain read from the URDF, against independent references."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from backend.kinematics import ArmKinematics
from protocol.urdf import Joint, Origin, Robot

from .reference import reference_fk, reference_frames

FK_TOL = 1e-12  # m and rotation-matrix entries: same arithmetic, different order
LINK_LENGTHS_M = (0.15, 0.80, 0.70, 0.10, 0.15, 0.15)  # the default arm (uw3.urdf), and the TCP
REACH_M = sum(LINK_LENGTHS_M)  # 2.05

# FK is defined for any angle; the limits only matter to the solver.
angles = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)
configurations = st.lists(angles, min_size=6, max_size=6)


def Rx(a):
    return Rotation.from_rotvec([a, 0, 0]).as_matrix()


def Ry(a):
    return Rotation.from_rotvec([0, a, 0]).as_matrix()


def Rz(a):
    return Rotation.from_rotvec([0, 0, a]).as_matrix()


def test_the_chain_is_the_six_arm_joints_of_the_urdf(kin, robot):
    assert kin.n == 6
    assert kin.names == [j.name for j in robot.arm_joints]
    assert kin.names == [
        "shoulder_azimuth",
        "shoulder_pitch",
        "elbow_pitch",
        "wrist_pitch",
        "wrist_yaw",
        "wrist_roll",
    ]
    assert kin.continuous.tolist() == [False] * 5 + [True]
    assert kin.lower[5] == -math.inf and kin.upper[5] == math.inf
    assert np.allclose(np.degrees(kin.lower[:5]), [-60, -30, -135, -60, -67], atol=0.01)
    assert np.allclose(np.degrees(kin.upper[:5]), [60, 90, 0, 60, 67], atol=0.01)
    assert np.allclose(np.degrees(kin.velocity_limits), [15, 15, 15, 25, 25, 60], atol=0.01)
    assert kin.reach_m == pytest.approx(REACH_M, abs=FK_TOL)


@given(configurations)
def test_fk_matches_the_scipy_reference(robot, kin, q):
    assert np.allclose(kin.fk(q), reference_fk(robot, q), atol=FK_TOL, rtol=0)


@given(configurations)
def test_link_frames_match_the_reference_and_end_at_the_tcp(robot, kin, q):
    frames = kin.link_frames(q)
    expected = reference_frames(robot, q)
    assert len(frames) == 7
    for got, want in zip(frames, expected, strict=True):
        assert np.allclose(got, want, atol=FK_TOL, rtol=0)
    assert np.array_equal(frames[-1], kin.fk(q))


@given(configurations)
def test_frames_3x4_are_the_base_then_the_link_frames(kin, q):
    frames = kin.frames_3x4(q)
    assert frames.shape == (kin.n + 2, 3, 4)
    assert np.array_equal(frames[0], np.eye(4)[:3])
    for got, want in zip(frames[1:], kin.link_frames(q), strict=True):
        assert np.array_equal(got, want[:3])


@given(configurations)
def test_fk_and_jacobian_agree_with_fk_and_jacobian(kin, q):
    T, J = kin.fk_and_jacobian(np.array(q))
    assert np.array_equal(T, kin.fk(q))
    assert np.array_equal(J, kin.jacobian(q))
    assert J.shape == (6, 6) and J.flags.c_contiguous


def test_zero_posture_is_stretched_along_base_x(kin):
    T = kin.fk(np.zeros(6))
    assert np.allclose(T[:3, 3], [REACH_M, 0, 0], atol=FK_TOL)
    assert np.allclose(T[:3, :3], np.eye(3), atol=FK_TOL)


@pytest.mark.parametrize(
    ("q_deg", "position", "rotation"),
    [
        # Azimuth about z swings the stretched arm in the horizontal plane.
        ([60, 0, 0, 0, 0, 0], [REACH_M * 0.5, REACH_M * math.sqrt(3) / 2, 0], Rz(math.pi / 3)),
        # Shoulder pitch +90 deg about y turns x into -z: the arm hangs down from the
        # shoulder joint, 0.15 m out from the azimuth axis.
        ([0, 90, 0, 0, 0, 0], [0.15, 0, -(REACH_M - 0.15)], Ry(math.pi / 2)),
        # Elbow -90 deg: the forearm (and everything after it) points up.
        ([0, 0, -90, 0, 0, 0], [0.95, 0, 1.10], Ry(-math.pi / 2)),
        # Wrist yaw +90 deg about z: the last 0.30 m (yaw-to-roll link and TCP) along +y.
        ([0, 0, 0, 0, 90, 0], [1.75, 0.30, 0], Rz(math.pi / 2)),
        # Wrist roll turns about the tool axis through the TCP: no translation.
        ([0, 0, 0, 0, 0, 73], [REACH_M, 0, 0], Rx(math.radians(73))),
        # Pitch +90 then elbow -90: upper arm down, forearm back to horizontal.
        ([0, 90, -90, 0, 0, 0], [0.15 + 1.10, 0, -0.80], np.eye(3)),
    ],
)
def test_known_postures_worked_out_by_hand(kin, q_deg, position, rotation):
    T = kin.fk(np.radians(q_deg))
    assert np.allclose(T[:3, 3], position, atol=1e-12)
    assert np.allclose(T[:3, :3], rotation, atol=1e-12)


def _synthetic_robot(rng) -> Robot:
    """A chain with rotated origins, tilted and negative axes, unnormalised axes and a
    fixed joint in the middle: every general path of the implementation."""
    links = ["base_link", "a", "b", "mid", "c", "d", "tcp"]
    kinds = ["revolute", "continuous", "fixed", "revolute", "revolute", "fixed"]
    axes = [(0, 0, 1), (0.3, -2.0, 0.5), (1, 0, 0), (0, -1, 0), (1, 1, 1), (1, 0, 0)]
    joints = []
    for k, kind in enumerate(kinds):
        origin = Origin(tuple(rng.uniform(-0.5, 0.5, 3)), tuple(rng.uniform(-math.pi, math.pi, 3)))
        joints.append(Joint(f"j{k}", kind, links[k], links[k + 1], origin, axes[k], -1.0, 1.0, 1.0))
    return Robot("synthetic", tuple(joints), ())


@pytest.mark.parametrize("seed", range(5))
def test_general_origins_and_axes_match_the_reference(seed):
    rng = np.random.default_rng(seed)
    robot = _synthetic_robot(rng)
    kin = ArmKinematics.from_urdf(robot)
    assert kin.n == 4
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, kin.n)
        frames = kin.link_frames(q)
        for got, want in zip(frames, reference_frames(robot, q), strict=True):
            assert np.allclose(got, want, atol=FK_TOL, rtol=0)


def test_a_prismatic_joint_in_the_chain_is_refused(robot):
    with pytest.raises(ValueError, match="prismatic"):
        ArmKinematics.from_urdf(robot, tip="jaw_left_finger")


def test_a_tip_not_below_the_base_is_refused(robot):
    with pytest.raises(ValueError, match="not below"):
        ArmKinematics.from_urdf(robot, tip="no_such_link")


@settings(max_examples=50)
@given(configurations)
def test_no_link_is_farther_from_the_shoulder_than_the_reach(kin, q):
    for T in kin.link_frames(q):
        assert np.linalg.norm(T[:3, 3] - kin.shoulder_m) <= kin.reach_m + FK_TOL
