"""The cameras' section of the rig configuration (protocol/cameras.py, [cameras] in rig.toml)."""

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from backend.vision import Camera
from protocol import DEFAULT_CONFIG_PATH
from protocol.cameras import DEFAULT_CAMERAS, CameraCalibration, Cameras
from protocol.config import load_section
from protocol.errors import ConfigError

ROTATION_TOL = 1e-12
PIXEL_TOL = 1e-9
NO_ENV = {}
BASE = dict(width=640, height=480, fx=500.0, fy=500.0, cx=319.5, cy=239.5, position_m=[0, 0, 1])


def test_the_shipped_rig_toml_holds_the_default_cameras():
    assert load_section("cameras", Cameras, DEFAULT_CONFIG_PATH, NO_ENV) == DEFAULT_CAMERAS


def test_default_pair_geometry():
    left, right = DEFAULT_CAMERAS.left, DEFAULT_CAMERAS.right
    baseline = np.linalg.norm(left.t_base_camera() - right.t_base_camera())
    assert baseline == pytest.approx(1.0)  # cameras at y = +-0.5 m
    assert (left.width, left.height, left.fx, left.cx) == (640, 480, 520.0, 319.5)


@pytest.mark.parametrize("side", ["left", "right"])
def test_look_at_puts_the_target_on_the_principal_point_with_image_up_near_base_z(side):
    calibration = getattr(DEFAULT_CAMERAS, side)
    camera = Camera.from_calibration(calibration)
    pixel = camera.project(np.array([calibration.look_at_m]))[0]
    np.testing.assert_allclose(pixel, [calibration.cx, calibration.cy], atol=PIXEL_TOL)
    R = calibration.R_base_camera()
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=ROTATION_TOL)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert R[2, 0] == pytest.approx(0.0, abs=ROTATION_TOL)  # image x (right) is horizontal
    assert R[2, 1] < 0.0  # image y (down) points down in the base


def test_look_along_base_x_gives_x_right_is_minus_y():
    R = CameraCalibration(**BASE, look_at_m=[2.0, 0.0, 1.0]).R_base_camera()
    np.testing.assert_allclose(R, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=ROTATION_TOL)


def test_quaternion_orientation_matches_scipy():
    quat = Rotation.from_euler("zyx", [30, -20, 100], degrees=True).as_quat()
    calibration = CameraCalibration(**BASE, orientation_xyzw=list(quat))
    np.testing.assert_allclose(
        calibration.R_base_camera(), Rotation.from_quat(quat).as_matrix(), atol=ROTATION_TOL
    )
    np.testing.assert_array_equal(calibration.K(), [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]])
    np.testing.assert_array_equal(calibration.dist(), np.zeros(5))


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ({}, "got neither"),
        ({"look_at_m": [1, 0, 0], "orientation_xyzw": [0, 0, 0, 1]}, "got both"),
        ({"orientation_xyzw": [0, 0, 0, 2]}, "unit quaternion"),
        ({"look_at_m": [0, 0, -1]}, "vertical"),
        ({"look_at_m": [0, 0, 1.001]}, "at least"),
        ({"look_at_m": [1, 0, 0], "cx": 700.0}, "principal point"),
        ({"look_at_m": [1, 0, 0], "distortion": [0, 0, 0]}, "at least 5"),
        ({"look_at_m": [1, 0, 0], "width": 4000}, "less than or equal to 1280"),
    ],
)
def test_invalid_calibrations_say_what_is_wrong(extra, words):
    with pytest.raises(ValidationError, match=words):
        CameraCalibration(**{**BASE, **extra})


def test_environment_override_and_error_names_the_key(tmp_path):
    text = DEFAULT_CONFIG_PATH.read_text(encoding="utf-8")
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    cameras = load_section("cameras", Cameras, path, {"UW3HIL_CAMERAS__LEFT__FX": "530.0"})
    assert cameras.left.fx == 530.0
    with pytest.raises(ConfigError, match=r"cameras\.right\.fy"):
        load_section("cameras", Cameras, path, {"UW3HIL_CAMERAS__RIGHT__FY": "-1.0"})
