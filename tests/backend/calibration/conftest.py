"""Synthetic views of the board: OpenCV's projection of known board poses through the
rig's configured cameras, with Gaussian pixel noise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from backend.calibration.detect import Detection
from protocol.board import DEFAULT_BOARD
from protocol.cameras import CameraCalibration, Cameras
from protocol.config import load_section
from rig.calibrate import poses

NOISE_PX = 0.1  # about what the emulator's rendered, JPEG-coded corners show


def project(
    camera: CameraCalibration, pose_base: np.ndarray, noise_px: float, rng
) -> Detection | None:
    """The board's corners as ``camera`` sees them at ``pose_base`` (cv2.projectPoints),
    those inside the image; None with fewer than six."""
    T = np.linalg.inv(camera.T_base_camera()) @ pose_base
    points = DEFAULT_BOARD.corners_m()
    rvec = cv2.Rodrigues(T[:3, :3])[0]
    uv, _ = cv2.projectPoints(points, rvec, T[:3, 3], camera.K(), camera.dist())
    uv = uv.reshape(-1, 2) + rng.normal(0.0, noise_px, (len(points), 2))
    depth = points @ T[:3, :3].T[:, 2] + T[2, 3]
    inside = (uv[:, 0] > 0) & (uv[:, 0] < camera.width - 1) & (uv[:, 1] > 0)
    inside &= (uv[:, 1] < camera.height - 1) & (depth > 0)
    ids = np.flatnonzero(inside)
    if len(ids) < 6:
        return None
    return Detection(ids, uv[ids], points[ids], len(ids) == len(points))


@pytest.fixture(scope="session")
def truth() -> Cameras:
    return load_section("cameras", Cameras)


@pytest.fixture(scope="session")
def board_views(truth: Cameras):
    """The emulator's scripted board poses, seen by both configured cameras."""
    rng = np.random.default_rng(11)
    placements = [p for _, p in poses.intrinsic_poses(truth, DEFAULT_BOARD)]
    placements += poses.stereo_poses(truth, DEFAULT_BOARD)
    return [
        (project(truth.left, p, NOISE_PX, rng), project(truth.right, p, NOISE_PX, rng))
        for p in placements
    ]
