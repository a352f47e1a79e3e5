"""The camera pair's pose in the arm's base frame: the board held in the jaw, seen by
fixed cameras (eye-to-hand).

For each arm pose i the TCP's pose in the base, ``T_base_tcp[i]``, comes from the joint
feedback and forward kinematics; the cameras see the board at ``T_cam_board[i]``
(`cv2.solvePnP` with the calibrated intrinsics). Both unknowns are constant:
``T_cam_board[i] = T_cam_base . T_base_tcp[i] . T_tcp_board`` (AX = ZB). Solved first in
closed form by `cv2.calibrateRobotWorldHandEye` (Shah's method; its "world" is our board,
its "gripper" our base and its "base" our TCP), then refined by least squares on the
reprojection error of every corner in both cameras, the right camera held to the left by
the stereo extrinsics. The motions are checked first (`check_motion`): rotations too small
or all about one axis leave the problem without a unique answer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .detect import Detection
from .errors import CalibrationError
from .intrinsics import Intrinsics, Stereo

MIN_POSES = 5
MIN_ROTATION_DEG = 5.0  # the largest rotation between two poses, at least
MIN_AXIS_SPREAD = 0.2  # the rotation axes' second singular value over the first, at least


@dataclass(frozen=True)
class Motion:
    """How the arm's poses turn: the largest rotation between two of them (deg) and how
    far their rotation axes spread (0: all about one axis, 1: evenly in a plane or more)."""

    poses: int
    largest_rotation_deg: float
    axis_spread: float


@dataclass(frozen=True)
class HandEye:
    """``T_base_left``, ``T_base_right``: the cameras' poses in the base (4x4, m);
    ``T_tcp_board`` where the board sits in the jaw; the RMS reprojection error (px) over
    both cameras and every view, per view its RMS; the closed-form start's left pose."""

    T_base_left: np.ndarray
    T_base_right: np.ndarray
    T_tcp_board: np.ndarray
    rms_px: float
    view_rms_px: list[float]
    closed_form_T_base_left: np.ndarray
    motion: Motion


def matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def inverse(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return matrix(R.T, -R.T @ t)


def check_motion(tcp_poses: Sequence[np.ndarray]) -> Motion:
    """The motion's spread, or `CalibrationError` when it cannot fix the hand-eye."""
    if len(tcp_poses) < MIN_POSES:
        raise CalibrationError(
            f"hand-eye: {len(tcp_poses)} arm pose(s) with the board seen; at least "
            f"{MIN_POSES} are needed"
        )
    rotations = Rotation.from_matrix(np.array([T[:3, :3] for T in tcp_poses]))
    vectors = []
    for i in range(len(rotations)):
        for j in range(i + 1, len(rotations)):
            vectors.append((rotations[i].inv() * rotations[j]).as_rotvec())
    vectors = np.array(vectors)
    angles = np.linalg.norm(vectors, axis=1)
    largest = math.degrees(float(angles.max()))
    if largest < MIN_ROTATION_DEG:
        raise CalibrationError(
            f"hand-eye: the arm's poses turn by {largest:.2f} deg at most; at least "
            f"{MIN_ROTATION_DEG:g} deg between some of them are needed, about two or more axes"
        )
    # Axes as lines (a sign does not make another axis): their scatter matrix's spread.
    big = vectors[angles > math.radians(MIN_ROTATION_DEG) / 2]
    axes = big / np.linalg.norm(big, axis=1, keepdims=True)
    singular = np.linalg.svd(axes, compute_uv=False)
    spread = float(singular[1] / singular[0]) if len(singular) > 1 else 0.0
    if spread < MIN_AXIS_SPREAD:
        raise CalibrationError(
            f"hand-eye: the arm's poses turn about one axis only (spread {spread:.3f}, at least "
            f"{MIN_AXIS_SPREAD:g} needed): move two or more wrist joints between the poses"
        )
    return Motion(len(tcp_poses), largest, spread)


def board_pose(detection: Detection, intrinsics: Intrinsics) -> np.ndarray:
    """T_cam_board of one view (`cv2.solvePnP`, iterative, from all its corners)."""
    ok, rvec, tvec = cv2.solvePnP(
        detection.points_m.reshape(-1, 1, 3),
        detection.pixels.reshape(-1, 1, 2),
        intrinsics.K,
        intrinsics.dist,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise CalibrationError("hand-eye: a view's board pose could not be solved")
    return matrix(cv2.Rodrigues(rvec)[0], tvec)


def solve_hand_eye(
    tcp_poses: Sequence[np.ndarray],
    views: Sequence[tuple[Detection | None, Detection | None]],
    stereo: Stereo,
) -> HandEye:
    """The cameras' poses in the base from the TCP poses (FK of the joint feedback) and
    the views of the board in the jaw at each (left, right detections; either may be
    None). The closed form uses the left camera's views, the refinement both."""
    left, right = stereo.left, stereo.right
    keep = [i for i, (a, _) in enumerate(views) if a is not None and a.usable()]
    poses = [np.asarray(tcp_poses[i], float) for i in keep]
    motion = check_motion(poses)
    seen = [board_pose(views[i][0], left) for i in keep]
    R_b, t_b, R_c, t_c = cv2.calibrateRobotWorldHandEye(
        [T[:3, :3] for T in seen],
        [T[:3, 3].reshape(3, 1) for T in seen],
        [T[:3, :3] for T in poses],
        [T[:3, 3].reshape(3, 1) for T in poses],
        method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    )
    T_cam_base, T_board_tcp = matrix(R_c, t_c), matrix(R_b, t_b)
    T_right_left = matrix(stereo.R, stereo.T)
    observations = []
    for i in range(len(views)):
        a, b = views[i]
        pose = np.asarray(tcp_poses[i], float)
        for camera, detection in (("left", a), ("right", b)):
            if detection is not None and detection.usable():
                observations.append((i, camera, pose, detection))
    if not observations:
        raise CalibrationError("hand-eye: no view of the board in the jaw")
    start = np.concatenate([_vector(T_cam_base), _vector(inverse(T_board_tcp))])

    def residuals(x: np.ndarray) -> np.ndarray:
        cam_base, tcp_board = _matrix(x[:6]), _matrix(x[6:])
        out = []
        for _, camera, pose, detection in observations:
            T = cam_base @ pose @ tcp_board
            intrinsics = left
            if camera == "right":
                T, intrinsics = T_right_left @ T, right
            rvec = cv2.Rodrigues(T[:3, :3])[0]
            uv, _ = cv2.projectPoints(
                detection.points_m, rvec, T[:3, 3], intrinsics.K, intrinsics.dist
            )
            out.append((uv.reshape(-1, 2) - detection.pixels).ravel())
        return np.concatenate(out)

    fit = least_squares(residuals, start, method="lm", xtol=1e-12, ftol=1e-12)
    cam_base, tcp_board = _matrix(fit.x[:6]), _matrix(fit.x[6:])
    r = residuals(fit.x).reshape(-1, 2)
    per_view, start_row = {}, 0
    for i, _, _, detection in observations:
        rows = r[start_row : start_row + detection.count]
        start_row += detection.count
        per_view.setdefault(i, []).append(rows)
    view_rms = [_rms(np.concatenate(v)) for _, v in sorted(per_view.items())]
    T_base_left = inverse(cam_base)
    return HandEye(
        T_base_left=T_base_left,
        T_base_right=T_base_left @ inverse(T_right_left),
        T_tcp_board=tcp_board,
        rms_px=_rms(r),
        view_rms_px=view_rms,
        closed_form_T_base_left=inverse(T_cam_base),
        motion=motion,
    )


def _vector(T: np.ndarray) -> np.ndarray:
    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])


def _matrix(x: np.ndarray) -> np.ndarray:
    return matrix(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6])


def _rms(residuals: np.ndarray) -> float:
    """RMS of 2D residuals (N, 2), px."""
    return float(np.sqrt((residuals**2).sum(axis=1).mean()))
