"""The [cameras] section and ROS camera_info: written, read back, the same cameras."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
import yaml

from backend.calibration import CalibrationError
from backend.calibration.output import (
    camera_info_yaml,
    cameras_from_camera_info,
    cameras_toml,
    read_camera_info,
)
from protocol.cameras import Cameras


def test_the_section_loads_as_the_hand_typed_one(truth):
    text = cameras_toml(truth, "from a test")
    loaded = Cameras.model_validate(tomllib.loads(text)["cameras"])
    for name in ("left", "right"):
        a, b = getattr(loaded, name), getattr(truth, name)
        np.testing.assert_allclose(a.K(), b.K(), atol=1e-9)
        np.testing.assert_allclose(a.dist(), b.dist(), atol=1e-9)
        np.testing.assert_allclose(a.t_base_camera(), b.t_base_camera(), atol=1e-9)
        np.testing.assert_allclose(a.R_base_camera(), b.R_base_camera(), atol=1e-8)
        assert a.orientation_xyzw is not None and a.look_at_m is None
        assert a.source == b.source
    backend = tomllib.loads(cameras_toml(truth, section="backend.cameras"))
    assert set(backend["backend"]["cameras"]) == {"left", "right"}


def test_camera_info_round_trips(truth, tmp_path):
    paths = []
    for name in ("left", "right"):
        path = tmp_path / f"{name}.yaml"
        path.write_text(camera_info_yaml(getattr(truth, name), name))
        paths.append(path)
        info = yaml.safe_load(path.read_text())
        assert info["distortion_model"] == "plumb_bob"
        assert info["camera_name"] == name
        assert info["projection_matrix"]["cols"] == 4
        assert info["rectification_matrix"]["data"] == np.eye(3).ravel().tolist()
    back = cameras_from_camera_info(*paths, truth)
    for name in ("left", "right"):
        a, b = getattr(back, name), getattr(truth, name)
        np.testing.assert_allclose(a.K(), b.K())
        np.testing.assert_allclose(a.dist(), b.dist())
        assert (a.width, a.height) == (b.width, b.height)
        np.testing.assert_allclose(a.R_base_camera(), b.R_base_camera())


def test_a_foreign_camera_info_file_is_read(tmp_path):
    # As ROS's camera_calibration writes it (four distortion terms: k3 zero).
    path = tmp_path / "cam.yaml"
    path.write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo/left\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [500.0, 0, 320.5, 0, 501.0, 240.5, 0, 0, 1]\n"
        "distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 4\n"
        "  data: [-0.1, 0.02, 0.001, 0.0]\n"
    )
    info = read_camera_info(path)
    assert info["fx"] == 500.0 and info["cy"] == 240.5
    assert info["distortion"] == [-0.1, 0.02, 0.001, 0.0, 0.0]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("image_width: 640\nimage_height: 480\ndistortion_model: equidistant\n", "only plumb_bob"),
        ("image_width: 640\nimage_height: 480\n", "camera_matrix must be a mapping"),
        ("[1, 2]\n", "not a camera_info mapping"),
    ],
)
def test_a_bad_camera_info_file_says_what_is_wrong(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=message):
        read_camera_info(path)
