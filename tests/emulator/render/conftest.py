"""Fixtures of the renderer tests: the rig's cameras, a strongly distorted one, a primitive."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from protocol.cameras import CameraCalibration, Cameras
from protocol.config import load_section

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


@dataclass(frozen=True)
class Part:
    """A test primitive: structurally what `emulator.render.geometry.Primitive` asks for."""

    shape: str
    size: tuple[float, ...]
    pose: np.ndarray
    rgb: tuple[float, float, float]
    name: str = "part"


def translation(position_m) -> np.ndarray:
    """A 4x4 pose with identity rotation at ``position_m`` (base frame, m)."""
    T = np.eye(4)
    T[:3, 3] = position_m
    return T


def facing(calibration: CameraCalibration, position_m) -> np.ndarray:
    """A 4x4 pose at ``position_m`` whose local +z points at the camera's optical centre."""
    z = calibration.t_base_camera() - np.asarray(position_m, float)
    z /= np.linalg.norm(z)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    T = translation(position_m)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    return T


def opencv_project(calibration: CameraCalibration, points_base) -> np.ndarray:
    """The oracle: cv2.projectPoints of base-frame points (N, 3) -> pixels (N, 2)."""
    R, t = calibration.R_base_camera(), calibration.t_base_camera()
    rvec, _ = cv2.Rodrigues(R.T)
    uv, _ = cv2.projectPoints(
        np.asarray(points_base, float).reshape(-1, 1, 3),
        rvec,
        -R.T @ t,
        calibration.K(),
        calibration.dist(),
    )
    return uv.reshape(-1, 2)


def point_at_pixel(calibration: CameraCalibration, pixel, depth_m: float) -> np.ndarray:
    """The base-frame point seen at ``pixel`` (u, v) at camera depth ``depth_m``."""
    src = np.array(pixel, float).reshape(1, 1, 2)
    x, y = cv2.undistortPoints(
        src, calibration.K(), calibration.dist(), criteria=UNDISTORT_CRITERIA
    ).ravel()
    camera = depth_m * np.array([x, y, 1.0])
    return calibration.R_base_camera() @ camera + calibration.t_base_camera()


@pytest.fixture(scope="session")
def rig_cameras() -> Cameras:
    """The cameras of protocol/rig.toml."""
    return load_section("cameras", Cameras)


STRONG = CameraCalibration(
    width=640,
    height=480,
    fx=600.0,
    fy=600.0,
    cx=322.0,
    cy=236.0,
    distortion=[-0.25, 0.0, 0.0005, -0.0005, 0.0],
    position_m=[0.0, 0.0, 0.45],
    look_at_m=[1.3, 0.0, -0.6],
)


@pytest.fixture(scope="session")
def strong() -> CameraCalibration:
    """A strongly distorted camera (k1 = -0.25, a little tangential distortion)."""
    return STRONG


@pytest.fixture(scope="session")
def hd(rig_cameras: Cameras) -> CameraCalibration:
    """A 1280 x 720 camera in the left camera's place."""
    update = {"width": 1280, "height": 720, "fx": 800.0, "fy": 800.0, "cx": 639.5, "cy": 359.5}
    return CameraCalibration.model_validate({**rig_cameras.left.model_dump(), **update})


BACKENDS = ("gl-egl", "numpy")


@functools.cache
def gl_missing() -> str | None:
    """Why this machine cannot run the GL renderer (None: it can)."""
    from emulator.render.backends import gl_unavailable

    return gl_unavailable()


@pytest.fixture(params=BACKENDS)
def renderer_cls(request: pytest.FixtureRequest) -> type:
    """Each renderer class in turn: the GL one (skipped where GL is missing) and NumPy's."""
    from emulator.render.backends import renderer_class

    if request.param == "gl-egl" and gl_missing():
        pytest.skip(f"GL renderer unavailable: {gl_missing()}")
    return renderer_class(request.param)
