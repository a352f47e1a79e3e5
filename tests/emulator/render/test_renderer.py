"""The renderer's pipeline: output format, painter's order, clipping, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from emulator.render.underwater import UnderwaterLook

from .conftest import Part, facing, opencv_project, point_at_pixel, translation

RED_BGR = np.array([0, 0, 255])
BLUE_BGR = np.array([255, 0, 0])
COLOUR_TOLERANCE = 2  # 8-bit units: plain flat colours are exact up to rounding
SEABED_Z_M = -0.9


def pixel(image: np.ndarray, uv) -> np.ndarray:
    u, v = np.round(uv).astype(int)
    return image[v, u].astype(int)


def assert_colour(image, uv, bgr) -> None:
    found = pixel(image, uv)
    assert np.abs(found - bgr).max() <= COLOUR_TOLERANCE, f"pixel {uv} is {found}, want {bgr}"


@pytest.mark.parametrize("look", [UnderwaterLook.plain(), UnderwaterLook()])
@pytest.mark.parametrize("camera", ["rig", "hd"])
def test_output_is_an_8_bit_bgr_image_of_the_calibrated_size(
    renderer_cls, rig_cameras, hd, camera, look
):
    calibration = rig_cameras.left if camera == "rig" else hd
    renderer = renderer_cls(calibration, look)
    centre = point_at_pixel(calibration, (calibration.cx, calibration.cy), 1.5)
    image = renderer.render([Part("box", (0.2, 0.2, 0.2), translation(centre), (1, 1, 1))], 0.3)
    assert image.shape == (calibration.height, calibration.width, 3) == renderer.shape
    assert image.dtype == np.uint8 and image.flags.c_contiguous


@pytest.mark.parametrize("near_first", [True, False])
def test_the_near_box_hides_the_far_box_whatever_the_input_order(
    renderer_cls, rig_cameras, near_first
):
    calibration = rig_cameras.left
    near_centre = point_at_pixel(calibration, (300, 220), 1.2)
    far_centre = point_at_pixel(calibration, (330, 250), 2.0)
    near = Part("box", (0.1, 0.1, 0.1), facing(calibration, near_centre), (1, 0, 0), "near")
    far = Part("box", (0.4, 0.4, 0.4), facing(calibration, far_centre), (0, 0, 1), "far")
    image = renderer_cls(calibration, UnderwaterLook.plain()).render(
        [near, far] if near_first else [far, near]
    )
    overlap, far_only = opencv_project(
        calibration, [near_centre, point_at_pixel(calibration, (360, 275), 2.0)]
    )
    assert_colour(image, overlap, RED_BGR)
    assert_colour(image, far_only, BLUE_BGR)


def test_objects_standing_on_a_plane_are_not_painted_over_by_it(renderer_cls, rig_cameras):
    """Mean depth alone paints seabed cells that reach under a box over its lower faces."""
    calibration = rig_cameras.left
    renderer = renderer_cls(calibration, UnderwaterLook.plain())
    seabed = Part("plane", (4.0, 4.0), translation((1.5, 0.0, SEABED_Z_M)), (0.2, 0.8, 0.2))
    side = 0.08
    wrong = []
    for x in np.arange(1.0, 2.2, 0.11):
        for y in np.arange(-0.5, 0.5, 0.13):
            box = Part("box", (side,) * 3, translation((x, y, SEABED_Z_M + side / 2)), (1, 0, 0))
            image = renderer.render([seabed, box])
            low_front = (x - side / 2 + 0.001, y, SEABED_Z_M + 0.012)  # 12 mm above the seabed
            uv = opencv_project(calibration, [low_front])[0]
            if np.abs(pixel(image, uv) - RED_BGR).max() > COLOUR_TOLERANCE:
                wrong.append((round(x, 2), round(y, 2)))
    assert not wrong, f"the seabed covers the foot of boxes at {wrong}"


def test_what_is_behind_the_camera_is_not_drawn(renderer_cls, rig_cameras):
    calibration = rig_cameras.left
    renderer = renderer_cls(calibration, UnderwaterLook.plain())
    empty = renderer.render([])
    R, t = calibration.R_base_camera(), calibration.t_base_camera()
    behind = [
        Part("box", (0.5, 0.5, 0.5), translation(t - 1.0 * R[:, 2]), (1, 0, 0)),
        Part("plane", (3.0, 3.0), facing(calibration, t - 0.5 * R[:, 2]), (1, 0, 0)),
        Part("cylinder", (0.1, 0.3), translation(t - 0.2 * R[:, 2] + 0.1 * R[:, 0]), (1, 0, 0)),
    ]
    np.testing.assert_array_equal(renderer.render(behind), empty)


def test_a_polygon_reaching_behind_the_camera_is_clipped_at_the_near_plane(
    renderer_cls, rig_cameras
):
    calibration = rig_cameras.left
    # one 20 m quad 0.3 m below the camera: two of its corners lie behind the camera
    renderer = renderer_cls(calibration, UnderwaterLook.plain(), max_edge_m=100.0)
    t = calibration.t_base_camera()
    floor = Part("plane", (20.0, 20.0), translation(t - (0.0, 0.0, 0.3)), (1, 0, 0), "floor")
    image = renderer.render([floor])
    red = np.abs(image.astype(int) - RED_BGR).max(axis=2) <= COLOUR_TOLERANCE
    assert red.all(), f"{np.count_nonzero(~red)} pixels of the floor are not red"


def test_what_lies_beyond_the_lens_fold_does_not_fold_into_the_image(renderer_cls, strong):
    """k1 = -0.25 maps x/z = 2 onto the principal point: such points must never be projected."""
    renderer = renderer_cls(strong, UnderwaterLook.plain())
    R, t = strong.R_base_camera(), strong.t_base_camera()
    parts = []
    for direction in [(2.0, 0.0), (-2.0, 0.1), (0.3, 2.0), (1.5, -1.5)]:
        ray = np.array([*direction, 1.0])
        centre = t + R @ (1.5 * ray / np.linalg.norm(ray))
        parts.append(Part("box", (0.1, 0.1, 0.1), facing(strong, centre), (0, 0, 1)))
    np.testing.assert_array_equal(renderer.render(parts), renderer.render([]))


def test_a_frame_is_a_pure_function_of_the_scene_time_and_seed(renderer_cls, rig_cameras):
    calibration = rig_cameras.left
    centre = point_at_pixel(calibration, (320, 240), 1.5)
    scene = [Part("box", (0.3, 0.3, 0.3), translation(centre), (0.9, 0.6, 0.2))]
    a = renderer_cls(calibration, seed=4).render(scene, 2.5)
    b = renderer_cls(calibration, seed=4).render(scene, 2.5)
    np.testing.assert_array_equal(a, b)
