"""Where the emulator's harness puts the board for the intrinsic and stereo views.

A scripted list, the same every run: for each camera, the board across its image at
0.9-1.6 m, turned 10-45 deg, kept only where every corner lands in that camera's image
and it is seen at most 45 deg from square on
(seeded draws); then views in front of both cameras at once, for the stereo pair. Poses
are the board's frame (`protocol.board`) in the base frame, 4x4.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from protocol.board import BoardSpec
from protocol.cameras import CameraCalibration, Cameras

PER_CAMERA = 40
ATTEMPTS = 50  # draws per view kept, at most
MARGIN_PX = 12  # every corner this far inside the image (the detector's window)
MIN_TILT_DEG, MAX_TILT_DEG = 10.0, 45.0
MAX_SLANT_DEG = 45.0  # the board seen more obliquely gives its corners less sharply
DEPTHS_M = (0.9, 1.6)
STEREO_TILTS_DEG = ((0, 0, 0), (25, 0, 0), (-25, 0, 0), (0, 25, 0), (0, -25, 0), (18, -18, 8))
STEREO_DEPTHS_M = (1.7, 2.1)


def corners_in_image(
    camera: CameraCalibration, board: BoardSpec, pose_base: np.ndarray, fraction: float = 1.0
) -> bool:
    """At least ``fraction`` of the board's inner corners at ``pose_base`` land inside
    ``camera``'s image (all of them and the board's outline for 1)."""
    T = np.linalg.inv(camera.T_base_camera()) @ pose_base
    points = board.corners_m() @ T[:3, :3].T + T[:3, 3]
    outline = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    outline[:, :2] *= board.size_m
    if fraction >= 1.0:
        points = np.vstack([points, outline @ T[:3, :3].T + T[:3, 3]])
    if np.any(points[:, 2] < 0.2):
        return False
    uv, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), camera.K(), camera.dist())
    uv = uv.reshape(-1, 2)
    inside_u = (uv[:, 0] > MARGIN_PX) & (uv[:, 0] < camera.width - 1 - MARGIN_PX)
    inside_v = (uv[:, 1] > MARGIN_PX) & (uv[:, 1] < camera.height - 1 - MARGIN_PX)
    inside = inside_u & inside_v
    return bool(
        inside.all() if fraction >= 1.0 else inside[: board.corner_count].mean() >= fraction
    )


def obliquity_deg(camera: CameraCalibration, board: BoardSpec, pose_base: np.ndarray) -> float:
    """The angle between the board's normal and the line of sight to its centre, deg."""
    T = np.linalg.inv(camera.T_base_camera()) @ pose_base
    width, height = board.size_m
    centre = T[:3, :3] @ [width / 2, height / 2, 0.0] + T[:3, 3]
    cosine = abs(float(T[:3, 2] @ centre)) / float(np.linalg.norm(centre))
    return math.degrees(math.acos(min(1.0, cosine)))


def _in_camera(
    camera: CameraCalibration,
    board: BoardSpec,
    pixel: tuple[float, float],
    depth_m: float,
    tilt_deg,
) -> np.ndarray:
    """The board's pose (base) with its centre on ``pixel``'s ray at ``depth_m``, upright
    in the image and turned by ``tilt_deg`` (x, y, z about the camera's axes)."""
    ray = cv2.undistortPoints(np.array([[pixel]], float), camera.K(), camera.dist()).ravel()
    centre = np.array([ray[0], ray[1], 1.0]) * depth_m
    R = Rotation.from_euler("xyz", tilt_deg, degrees=True).as_matrix()
    width, height = board.size_m
    pose = np.eye(4)
    pose[:3, :3] = R
    pose[:3, 3] = centre - R @ [width / 2, height / 2, 0.0]
    return camera.T_base_camera() @ pose


def intrinsic_poses(
    cameras: Cameras, board: BoardSpec, per_camera: int = PER_CAMERA, seed: int = 0
) -> list[tuple[str, np.ndarray]]:
    """(camera the view is for, board pose in the base) for each camera in turn: centres
    anywhere in the image, depths in `DEPTHS_M`, turned by up to `MAX_TILT_DEG` about an
    axis mostly in the image plane; kept where every corner is inside that camera's image.
    Seeded: the same list every run."""
    rng = np.random.default_rng(seed)
    out = []
    for name in ("left", "right"):
        camera: CameraCalibration = getattr(cameras, name)
        taken = 0
        for _ in range(per_camera * ATTEMPTS):
            pixel = (rng.uniform(0.1, 0.9) * camera.width, rng.uniform(0.1, 0.9) * camera.height)
            axis = rng.normal(size=3) * [1.0, 1.0, 0.3]
            angle = math.radians(rng.uniform(MIN_TILT_DEG, MAX_TILT_DEG))
            tilt = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle)
            depth = rng.uniform(*DEPTHS_M)
            pose = _in_camera(camera, board, pixel, depth, tilt.as_euler("xyz", degrees=True))
            slant = obliquity_deg(camera, board, pose)
            if slant <= MAX_SLANT_DEG and corners_in_image(camera, board, pose):
                out.append((name, pose))
                taken += 1
                if taken == per_camera:
                    break
    return out


def stereo_poses(cameras: Cameras, board: BoardSpec) -> list[np.ndarray]:
    """Board poses (base) whose every corner both cameras see."""
    left, right = cameras.left, cameras.right
    middle = (left.T_base_camera() + right.T_base_camera()) / 2
    frame = left.T_base_camera().copy()
    frame[:3, 3] = middle[:3, 3]
    out = []
    for depth in STEREO_DEPTHS_M:
        for tilt in STEREO_TILTS_DEG:
            R = Rotation.from_euler("xyz", tilt, degrees=True).as_matrix()
            width, height = board.size_m
            local = np.eye(4)
            local[:3, :3] = R
            local[:3, 3] = np.array([0.0, 0.0, depth]) - R @ [width / 2, height / 2, 0.0]
            pose = frame @ local
            if corners_in_image(left, board, pose) and corners_in_image(right, board, pose):
                out.append(pose)
    return out
