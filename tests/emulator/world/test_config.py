"""The scene configuration and `validate_scene`: the defaults are valid with the rig's
cameras; each kind of invalid scene is refused with a reason that names the objects."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from backend.config import AssistConfig
from emulator.world import geometry as geo
from emulator.world.config import validate_scene
from emulator.world.validate import key_points
from protocol.cameras import DEFAULT_CAMERAS, Cameras
from protocol.config import load_section
from protocol.site import bucket_pose

from .conftest import scene_with

IMAGE_MARGIN_PX = 5.0  # the defaults keep every key point at least this far inside


@pytest.fixture(scope="module")
def rig_cameras() -> Cameras:
    """The cameras of protocol/rig.toml, without environment overrides."""
    return load_section("cameras", Cameras, environ={})


def test_default_scene_is_valid_with_the_rig_cameras(scene, rig_cameras):
    # validate_scene raises ValueError with the reason when a scene is refused.
    assert validate_scene(scene, rig_cameras) is None
    assert validate_scene(scene, DEFAULT_CAMERAS) is None


def test_default_key_points_project_inside_both_images_with_a_margin(scene, rig_cameras):
    """Independent of the validator: project with OpenCV from the calibration directly."""
    for camera in (rig_cameras.left, rig_cameras.right):
        R = camera.R_base_camera().T
        tvec = -R @ camera.t_base_camera()
        points = np.array([p for _, p in key_points(scene)])
        pixels, _ = cv2.projectPoints(points, cv2.Rodrigues(R)[0], tvec, camera.K(), camera.dist())
        u, v = pixels.reshape(-1, 2).T
        assert np.all((points @ R.T + tvec)[:, 2] > 0.5)
        assert u.min() >= IMAGE_MARGIN_PX and u.max() <= camera.width - IMAGE_MARGIN_PX
        assert v.min() >= IMAGE_MARGIN_PX and v.max() <= camera.height - IMAGE_MARGIN_PX


def test_key_points_cover_bucket_handle_and_cable(scene):
    labels = [label for label, _ in key_points(scene)]
    n_cable = len(scene.cable.points_m)
    assert sum(label.startswith("bucket corner") for label in labels) == 8
    assert sum(label.startswith("tool handle") for label in labels) == 3
    assert sum(label.startswith("cable") for label in labels) == 2 * n_cable - 1


def test_tool_length_is_the_backend_t_tool(scene):
    assert scene.tool.length_mm == AssistConfig().tool_length_mm


def test_default_tool_stands_in_the_bucket_on_its_fingertips(scene):
    local = np.linalg.inv(bucket_pose(scene.bucket)) @ geo.initial_tool_pose(scene)
    height = scene.tool.length_mm / 1000 + scene.tool.jaws.tip_beyond_m
    np.testing.assert_allclose(local, geo.translation([0.0, 0.0, height]), atol=1e-12)
    rim_m = scene.bucket.inner_size_m[2]
    handle_bottom_m = height - scene.tool.handle.radius_m
    assert handle_bottom_m > rim_m + 0.05  # the handle stands clear above the rim


def test_default_cable_rests_on_the_seabed(scene):
    z = np.array(scene.cable.points_m)[:, 2]
    np.testing.assert_allclose(z, scene.seabed_z_m + scene.cable.radius_m, atol=1e-9)


# -- refusals ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("changes", "names"),
    [
        ({"bucket.position_m": [-0.5, 0.0, 0.0]}, ["ROV box 'frame'", "bucket"]),
        ({"rov.2.pose.position_m": [-0.6, 0.0, 0.3]}, ["ROV box 'frame'", "ROV box 'equipment'"]),
        ({"cable.points_m.0": [1.35, -0.62, -1.2]}, ["bucket", "cable segment 0"]),
    ],
)
def test_objects_inside_each_other_are_refused(changes, names):
    with pytest.raises(ValueError, match="inside each other") as error:
        validate_scene(scene_with(changes))
    for name in names:
        assert name in str(error.value)


def test_tool_through_the_bucket_wall_is_refused(scene):
    sideways = geo.initial_tool_pose(scene) @ geo.translation([0.08, 0.0, 0.0])
    pose = {"position_m": sideways[:3, 3].tolist(), "rpy_deg": scene.bucket.rpy_deg}
    with pytest.raises(ValueError, match="tool goes through the bucket's walls"):
        validate_scene(scene_with({"tool.initial_pose": pose}))


def test_cable_below_the_seabed_is_refused():
    sunk = scene_with({"cable.points_m.3": [1.6, 0.3, -1.59]})
    with pytest.raises(ValueError, match=r"cable point 3 at z = -1\.590 m is below the seabed"):
        validate_scene(sunk)


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"rov.1.pose.position_m": [-0.55, 0.0, -1.58]}, "ROV box 'skid'"),
        ({"bucket.position_m": [1.4, -0.65, -1.55]}, "bucket"),
    ],
)
def test_solids_below_the_seabed_are_refused(changes, name):
    with pytest.raises(ValueError, match="below the seabed") as error:
        validate_scene(scene_with(changes))
    assert str(error.value).startswith(name)


def test_cable_out_of_one_view_is_refused_naming_the_point_and_camera():
    wide = scene_with({"cable.points_m.8": [1.9, 3.0, -1.58]})
    validate_scene(wide)  # fine without cameras
    with pytest.raises(ValueError, match=r"cable point 8 .* outside the left camera's image"):
        validate_scene(wide, DEFAULT_CAMERAS)


def test_handle_behind_the_cameras_is_refused():
    above = scene_with({"tool.initial_pose": {"position_m": [-0.1, 0.0, 1.5]}})
    validate_scene(above)
    with pytest.raises(ValueError, match=r"tool handle .* is behind the left camera"):
        validate_scene(above, DEFAULT_CAMERAS)


def test_cable_too_thin_for_the_tool_jaws_is_refused():
    with pytest.raises(ValueError, match="cannot grip the cable"):
        validate_scene(scene_with({"cable.radius_m": 0.004}))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"tool.handle.axis": [0.0, 1.0, 0.5]}, "perpendicular"),
        ({"tool.jaws.open_gap_mm": 5.0}, "must exceed closed_gap_mm"),
        ({"rov.1.name": "frame"}, "repeated or reserved"),
        ({"cable.points_m.1": [1.15, 0.2867, -1.58]}, "repeats the point before it"),
        ({"bucket.rgb": [0.1, 1.2, 0.0]}, "0 .. 1"),
    ],
)
def test_malformed_sections_fail_validation(changes, message):
    with pytest.raises(ValidationError, match=message):
        scene_with(changes)
