"""The printed calibration board: both renderers draw it where OpenCV projects it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.render.underwater import UnderwaterLook
from emulator.world.meshes import BOARD_NAME, board_primitive
from protocol.board import DEFAULT_BOARD

from .conftest import opencv_project

CORNER_RMS_PX = 0.25  # the calibration asks for 0.3 px of reprojection error in all
CORNER_MAX_PX = 0.6


def board_pose(calibration, in_camera_xyz_m, euler_deg) -> np.ndarray:
    """The board's frame (base) placed ``in_camera_xyz_m`` in front of the camera (its
    corner), turned by ``euler_deg`` (camera axes) from facing it square on."""
    T_base_camera = calibration.T_base_camera()
    board = np.eye(4)
    board[:3, :3] = Rotation.from_euler("xyz", euler_deg, degrees=True).as_matrix()
    board[:3, 3] = in_camera_xyz_m
    return T_base_camera @ board


@pytest.mark.parametrize(
    ("look", "place"),
    [
        (UnderwaterLook.plain(), ((-0.3, -0.2, 1.4), (15, -30, 5))),
        (UnderwaterLook(marine_snow=0), ((-0.45, -0.1, 1.7), (-25, 20, -10))),
    ],
    ids=["plain", "underwater-no-snow"],
)
def test_the_board_is_drawn_where_opencv_projects_its_corners(
    renderer_cls, rig_cameras, look, place
):
    camera = rig_cameras.left
    pose = board_pose(camera, *place)
    renderer = renderer_cls(camera, look, 0, textures={BOARD_NAME: DEFAULT_BOARD.image()})
    image = renderer.render([board_primitive(DEFAULT_BOARD, pose)], 0.0)
    detector = cv2.aruco.CharucoDetector(DEFAULT_BOARD.board())
    corners, ids, _, _ = detector.detectBoard(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    assert ids is not None and len(ids) == DEFAULT_BOARD.corner_count
    points = DEFAULT_BOARD.corners_m()[ids.ravel()]
    truth = opencv_project(camera, (pose[:3, :3] @ points.T).T + pose[:3, 3])
    error = corners.reshape(-1, 2) - truth
    assert np.sqrt((error**2).sum(axis=1).mean()) < CORNER_RMS_PX
    assert np.abs(error).max() < CORNER_MAX_PX


def test_a_plane_without_a_texture_is_drawn_flat(renderer_cls, rig_cameras):
    camera = rig_cameras.left
    pose = board_pose(camera, (-0.3, -0.2, 1.4), (0, 0, 0))
    plain = board_primitive(DEFAULT_BOARD, pose)
    renderer = renderer_cls(
        camera, UnderwaterLook.plain(), 0, textures={"other": np.zeros((4, 4), np.uint8)}
    )
    image = renderer.render([plain], 0.0)
    centre = opencv_project(camera, [pose[:3, :3] @ [0.35, 0.25, 0.0] + pose[:3, 3]])[0]
    u, v = np.rint(centre).astype(int)
    assert image[v - 20 : v + 20, u - 20 : u + 20].std() < 1.0  # no squares: one colour
