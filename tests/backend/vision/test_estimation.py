"""estimate_pose on noise-free taps of random scenes: exact recovery, OpenCV triangulation."""

import cv2
import numpy as np
import pytest

from backend.vision import EstimationConfig, estimate_pose

from .scenes import (
    axis_errors_deg,
    epipolar_normal,
    random_camera,
    random_scene,
    toward_camera_scene,
    unit,
    well_conditioned,
    with_axis_in_epipolar_plane,
)

POSITION_TOL_M = 1e-6
AXIS_TOL_DEG = 1e-4
FLIPPED_DEG = 179.0  # an axis estimated with the wrong sign
N_SCENES = 1500
PAPER = EstimationConfig(sign_rule="paper")
CONVERGED = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def conditioned_scenes(seed: int, count: int):
    rng = np.random.default_rng(seed)
    scenes = [random_scene(rng) for _ in range(count)]
    return [scene for scene in scenes if well_conditioned(scene)]


@pytest.fixture(scope="module")
def scenes():
    found = conditioned_scenes(20210483, N_SCENES)
    assert len(found) > N_SCENES // 2  # the generator mostly makes usable scenes
    return found


def triangulate_cv2(scene, taps) -> np.ndarray:
    """T from cv2.triangulatePoints on the undistorted T taps with K [R^T | -R^T C]."""
    matrices, points = [], []
    for camera, image in ((scene.left, taps.left), (scene.right, taps.right)):
        rt = camera.R.T
        matrices.append(camera.K @ np.column_stack([rt, -rt @ camera.centre]))
        pixel = np.array([[image.t]], dtype=float)
        points.append(
            cv2.undistortPoints(
                pixel, camera.K, camera.dist, P=camera.K, criteria=CONVERGED
            ).reshape(2, 1)
        )
    homogeneous = cv2.triangulatePoints(matrices[0], matrices[1], points[0], points[1]).ravel()
    return homogeneous[:3] / homogeneous[3]


def test_random_scenes_are_recovered_exactly(scenes):
    for index, scene in enumerate(scenes):
        estimate = estimate_pose(scene.left, scene.right, scene.taps())
        position_error = np.linalg.norm(estimate.position - scene.origin)
        axis_errors = axis_errors_deg(estimate.rotation, scene.rotation)
        assert position_error < POSITION_TOL_M, f"scene {index}: {position_error} m"
        assert axis_errors.max() < AXIS_TOL_DEG, f"scene {index}: {axis_errors} deg"
        assert estimate.ray_gap_m < POSITION_TOL_M
        assert not (estimate.sign_ambiguous_x or estimate.sign_ambiguous_y)
        np.testing.assert_allclose(estimate.pose[:3, :3], estimate.rotation)
        assert np.linalg.det(estimate.rotation) == pytest.approx(1.0)


def test_t_star_agrees_with_opencv_triangulation(scenes):
    for scene in scenes[:200]:
        taps = scene.taps()
        estimate = estimate_pose(scene.left, scene.right, taps)
        np.testing.assert_allclose(
            estimate.position, triangulate_cv2(scene, taps), atol=POSITION_TOL_M
        )


def test_x_and_y_taps_may_be_different_points_in_the_two_images(scenes):
    scene = scenes[0]
    assert scene.lengths_m[0] != scene.lengths_m[1]  # X in image 1 is not X in image 2
    estimate = estimate_pose(scene.left, scene.right, scene.taps())
    assert axis_errors_deg(estimate.rotation, scene.rotation).max() < AXIS_TOL_DEG


def test_the_paper_rule_is_right_or_flags_on_random_scenes(scenes):
    wrong = 0
    for scene in scenes:
        estimate = estimate_pose(scene.left, scene.right, scene.taps(), PAPER)
        if axis_errors_deg(estimate.rotation, scene.rotation).max() > AXIS_TOL_DEG:
            wrong += 1
            assert estimate.sign_ambiguous_x or estimate.sign_ambiguous_y
    assert wrong < 0.02 * len(scenes)


@pytest.mark.parametrize("pixel", [(319.5, 360.0), (319.5, 120.0), (160.0, 239.5)])
@pytest.mark.parametrize("tilt", [0.05, 0.15])
def test_axis_towards_camera_1_flips_eq2_but_not_the_robust_rule(left, right, pixel, tilt):
    scene = toward_camera_scene(left, right, pixel, tilt, depth_m=1.6)
    assert well_conditioned(scene)
    taps = scene.taps()
    paper = estimate_pose(left, right, taps, PAPER)
    assert axis_errors_deg(paper.rotation, scene.rotation)[0] > FLIPPED_DEG
    assert paper.sign_ambiguous_x
    robust = estimate_pose(left, right, taps)
    assert axis_errors_deg(robust.rotation, scene.rotation).max() < AXIS_TOL_DEG
    assert not robust.sign_ambiguous_x


def test_axis_towards_camera_1_on_random_cameras():
    """Eq. 2 fails whenever 0 < tilt < |p| (see toward_camera_scene); the vote never does."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(300):
        origin = rng.uniform([0.8, -0.6, -1.0], [1.8, 0.6, -0.2])
        c1 = origin + rng.uniform(0.8, 2.0) * unit(rng.normal(size=3))
        c2 = origin + rng.uniform(0.8, 2.0) * unit(rng.normal(size=3))
        left = random_camera(rng, c1, origin + rng.normal(scale=0.3, size=3))
        right = random_camera(rng, c2, origin)
        pixel = tuple(left.project(origin[None])[0])
        r = np.linalg.norm(left.undistort(np.array([pixel]))[0])
        depth = float(left.depth(origin))
        scene = toward_camera_scene(left, right, pixel, rng.uniform(0.2, 0.8) * r, depth)
        if not well_conditioned(scene):
            continue
        checked += 1
        paper = estimate_pose(left, right, scene.taps(), PAPER)
        assert axis_errors_deg(paper.rotation, scene.rotation)[0] > FLIPPED_DEG
        assert paper.sign_ambiguous_x
        robust = estimate_pose(left, right, scene.taps())
        assert axis_errors_deg(robust.rotation, scene.rotation).max() < AXIS_TOL_DEG
    assert checked >= 30


@pytest.mark.parametrize("axis", [0, 1])
def test_an_axis_in_the_epipolar_plane_is_recovered_from_the_other(scenes, axis):
    """Eq. 3 in the limit: e.g. a normal parallel to a horizontal stereo baseline."""
    checked = 0
    for scene in scenes[:300]:
        weak = with_axis_in_epipolar_plane(scene, axis)
        if not well_conditioned(weak, weak_axis=axis):
            continue
        if np.linalg.norm(np.cross(epipolar_normal(weak), weak.rotation[:, 1 - axis])) < 0.2:
            continue  # the kept axis nearly normal to the plane: refused, tested elsewhere
        checked += 1
        estimate = estimate_pose(weak.left, weak.right, weak.taps())
        assert axis_errors_deg(estimate.rotation, weak.rotation).max() < AXIS_TOL_DEG
        assert estimate.kept == "xy"[1 - axis]
        weak_angle = (estimate.plane_angle_x_rad, estimate.plane_angle_y_rad)[axis]
        assert weak_angle < np.radians(EstimationConfig().min_plane_angle_deg)
    assert checked >= 50


def test_eq3_keeps_the_axis_whose_planes_meet_at_the_larger_angle(scenes):
    for scene in scenes[:100]:
        estimate = estimate_pose(scene.left, scene.right, scene.taps())
        larger = "x" if estimate.plane_angle_x_rad >= estimate.plane_angle_y_rad else "y"
        assert estimate.kept == larger
