"""Known object poses and the taps an ideal operator would give for them: the projections
of the object's points through the cameras' calibration (OpenCV, independently of the
backend's own camera model). Used by `uw3hil bench` and the HIL tests."""

from __future__ import annotations

import cv2
import numpy as np

from backend.vision import ImageTaps, Taps
from protocol.cameras import CameraCalibration, Cameras

TAP_AXIS_LENGTH_M = 0.20  # X and Y taps this far along the object's axes


def object_pose(position_m, approach, normal) -> np.ndarray:
    """4x4 pose with x = approach, y = normal (orthogonalised), z = x cross y."""
    x = np.asarray(approach, float)
    x /= np.linalg.norm(x)
    y = np.asarray(normal, float) - (np.asarray(normal, float) @ x) * x
    y /= np.linalg.norm(y)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    pose[:3, 3] = position_m
    return pose


# An object in front of and below the arm base, approached forward and down; its normal
# is turned 30 deg off the stereo baseline (an axis along the baseline cannot be told
# from the two views: both planes through it coincide).
DEFAULT_OBJECT = object_pose([1.62, 0.27, -0.82], [0.842, 0.206, -0.498], [0.109, 0.839, 0.532])


def project(calibration: CameraCalibration, points: np.ndarray) -> np.ndarray:
    R_cam_base = calibration.R_base_camera().T
    tvec = -R_cam_base @ calibration.t_base_camera()
    rvec, _ = cv2.Rodrigues(R_cam_base)
    pixels, _ = cv2.projectPoints(
        np.asarray(points, float).reshape(-1, 1, 3),
        rvec,
        tvec,
        calibration.K(),
        calibration.dist(),
    )
    return pixels.reshape(-1, 2)


def ideal_taps(
    cameras: Cameras,
    pose: np.ndarray,
    noise_px: float = 0.0,
    rng=None,
    axis_length_m: float = TAP_AXIS_LENGTH_M,
) -> dict:
    """T, X, Y taps in both images as ``{"left": {"t": (u, v), ...}, "right": {...}}``, X
    and Y ``axis_length_m`` along the object's axes."""
    origin = pose[:3, 3]
    points = np.array(
        [origin, origin + axis_length_m * pose[:3, 0], origin + axis_length_m * pose[:3, 1]]
    )
    rng = rng or np.random.default_rng(0)
    taps = {}
    for side in ("left", "right"):
        pixels = project(getattr(cameras, side), points)
        if noise_px:
            pixels = pixels + rng.normal(0.0, noise_px, pixels.shape)
        taps[side] = {k: tuple(map(float, p)) for k, p in zip("txy", pixels, strict=True)}
    return taps


def taps_json(raw: dict) -> dict:
    """The ``{"left": {"t": (u, v), ...}, ...}`` form of `ideal_taps` as the API's
    `POST /targets` body."""
    return {side: {k: list(p) for k, p in points.items()} for side, points in raw.items()}


def as_taps(raw: dict) -> Taps:
    """The ``{"left": {"t": (u, v), ...}, ...}`` form of `ideal_taps` as estimator input."""
    return Taps(*(ImageTaps(*(raw[side][k] for k in "txy")) for side in ("left", "right")))
