"""Hand-eye on synthetic views of the board in the jaw: the TCP poses from the URDF's
forward kinematics at the calibration postures, the views from OpenCV's projection."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.calibration import CalibrationError
from backend.calibration.handeye import MIN_POSES, check_motion, solve_hand_eye
from backend.calibration.intrinsics import Intrinsics, Stereo
from backend.kinematics import ArmKinematics
from protocol.board import DEFAULT_BOARD
from rig.calibrate.arm import board_in_tcp, candidate_postures

from .conftest import NOISE_PX, project

POSITION_MM = 3.0
ANGLE_DEG = 0.2


def _known(camera) -> Intrinsics:
    return Intrinsics((camera.width, camera.height), camera.K(), camera.dist(), 0.0, [], [], [], [])


@pytest.fixture(scope="module")
def stereo(truth) -> Stereo:
    T = np.linalg.inv(truth.right.T_base_camera()) @ truth.left.T_base_camera()
    return Stereo(T[:3, :3], T[:3, 3], 0.0, [], [], _known(truth.left), _known(truth.right))


def views_at(postures, truth, rng):
    kinematics = ArmKinematics.from_urdf()
    tcp = [kinematics.fk(q) for q in postures]
    board = board_in_tcp(DEFAULT_BOARD)
    views = [
        (
            project(truth.left, T @ board, NOISE_PX, rng),
            project(truth.right, T @ board, NOISE_PX, rng),
        )
        for T in tcp
    ]
    return tcp, views


def test_the_cameras_poses_in_the_base_are_recovered(truth, stereo):
    rng = np.random.default_rng(5)
    tcp, views = views_at(candidate_postures(), truth, rng)
    result = solve_hand_eye(tcp, views, stereo)
    for estimate, camera in ((result.T_base_left, truth.left), (result.T_base_right, truth.right)):
        true = camera.T_base_camera()
        assert np.linalg.norm(estimate[:3, 3] - true[:3, 3]) * 1000 < POSITION_MM
        turn = Rotation.from_matrix(estimate[:3, :3] @ true[:3, :3].T).magnitude()
        assert np.degrees(turn) < ANGLE_DEG
    held = np.linalg.inv(board_in_tcp(DEFAULT_BOARD)) @ result.T_tcp_board
    assert np.linalg.norm(held[:3, 3]) * 1000 < POSITION_MM
    assert result.rms_px < 0.3
    assert len(result.view_rms_px) == len(tcp)


def test_rotations_about_one_axis_only_are_refused(truth, stereo):
    centre = candidate_postures()[0]
    roll_only = []
    for angle in np.radians([-20, -10, 0, 10, 20, 30]):
        q = centre.copy()
        q[5] += angle
        roll_only.append(q)
    tcp, views = views_at(roll_only, truth, np.random.default_rng(1))
    with pytest.raises(CalibrationError, match="about one axis only"):
        solve_hand_eye(tcp, views, stereo)


def test_too_small_a_motion_is_refused():
    kinematics = ArmKinematics.from_urdf()
    centre = candidate_postures()[0]
    tiny = [
        kinematics.fk(centre + np.radians(d) * np.eye(6)[j % 6]) for j, d in enumerate([0.5] * 6)
    ]
    with pytest.raises(CalibrationError, match=r"turn by .* at most; at least 5 deg"):
        check_motion(tiny)


def test_too_few_poses_say_how_many_are_needed():
    kinematics = ArmKinematics.from_urdf()
    few = [kinematics.fk(q) for q in candidate_postures()[: MIN_POSES - 1]]
    with pytest.raises(CalibrationError, match=f"at least {MIN_POSES} are needed"):
        check_motion(few)
