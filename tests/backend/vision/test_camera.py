"""Camera: OpenCV projection, undistortion and rays against hand-computed pinhole geometry."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.vision import Camera

RAY_TOL_M = 1e-9
NORMALISED_TOL = 1e-9  # tight enough to catch cv2's default 5-iteration undistortion (~1e-7)
PIXEL_TOL = 1e-9

# Normalised coordinates inside the default 640x480, fx = 520 image, and depths in metres.
in_view = st.tuples(st.floats(-0.55, 0.55), st.floats(-0.42, 0.42), st.floats(0.2, 6.0))


def point_in_view(camera: Camera, x: float, y: float, z: float) -> np.ndarray:
    """The base-frame point at camera-frame (x z, y z, z), built by hand."""
    return camera.centre + camera.R @ np.array([x * z, y * z, z])


@settings(max_examples=200, deadline=None)
@given(in_view)
def test_project_then_ray_passes_through_the_point(left, xyz):
    point = point_in_view(left, *xyz)
    origin, direction = left.ray(tuple(left.project(point[None])[0]))
    assert np.linalg.norm(direction) == pytest.approx(1.0)
    offset = point - origin
    distance = np.linalg.norm(offset - (offset @ direction) * direction)
    assert distance < RAY_TOL_M
    assert offset @ direction > 0.0


@settings(max_examples=200, deadline=None)
@given(in_view)
def test_undistort_of_projection_is_the_pinhole_normalised_point(right, xyz):
    point = point_in_view(right, *xyz)
    camera_frame = right.R.T @ (point - right.centre)
    expected = camera_frame[:2] / camera_frame[2]
    got = right.undistort(right.project(point[None]))[0]
    np.testing.assert_allclose(got, expected, atol=NORMALISED_TOL)


def test_without_distortion_projection_is_the_pinhole_model(left):
    plain = Camera.from_arrays(left.K, np.zeros(5), left.R, left.centre, left.width, left.height)
    point = point_in_view(plain, 0.3, -0.2, 2.0)
    u = plain.K[0, 0] * 0.3 + plain.K[0, 2]
    v = plain.K[1, 1] * -0.2 + plain.K[1, 2]
    np.testing.assert_allclose(plain.project(point[None])[0], [u, v], atol=PIXEL_TOL)


def test_projection_matrix_agrees_with_cv2_on_undistorted_pixels(left):
    point = point_in_view(left, -0.4, 0.3, 1.5)
    homogeneous = left.projection_matrix() @ np.append(point, 1.0)
    undistorted = cv2.undistortPoints(
        left.project(point[None]).reshape(-1, 1, 2),
        left.K,
        left.dist,
        P=left.K,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12),
    )
    np.testing.assert_allclose(homogeneous[:2] / homogeneous[2], undistorted.ravel(), atol=1e-6)


def test_depth_and_in_image(left):
    ahead = point_in_view(left, 0.1, 0.1, 2.5)
    behind = left.centre - 0.5 * left.R[:, 2]
    assert left.depth(ahead) == pytest.approx(2.5)
    assert left.depth(behind) == pytest.approx(-0.5)
    np.testing.assert_allclose(left.depth(np.array([ahead, behind])), [2.5, -0.5])
    assert left.in_image((-0.5, -0.5)) and left.in_image((639.5, 479.5))
    assert not left.in_image((-0.6, 10.0)) and not left.in_image((10.0, 479.6))


def test_arrays_are_read_only(left):
    for array in (left.K, left.dist, left.R, left.centre):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0.0


def test_a_non_rotation_is_refused(left):
    with pytest.raises(ValueError, match="rotation matrix"):
        Camera.from_arrays(left.K, left.dist, 2.0 * np.eye(3), left.centre, 640, 480)
    with pytest.raises(ValueError, match="rotation matrix"):
        Camera.from_arrays(left.K, left.dist, np.diag([1.0, 1.0, -1.0]), left.centre, 640, 480)
