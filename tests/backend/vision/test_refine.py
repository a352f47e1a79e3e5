"""The least-squares refinement: exact on ideal taps from a biased start, checked against
OpenCV's projection of the refined pose; more accurate than the plain estimate under
noise; its covariance (J^T J)^-1 against Monte Carlo; extra taps along an axis."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from backend.vision import DegenerateTaps, EstimationConfig, Taps, estimate_pose
from backend.vision.checked import checked_refined
from backend.vision.refine import refine_pose, residuals, view_taps
from backend.vision.taps import AxisTaps

from .scenes import random_scene, well_conditioned
from .test_uncertainty import as_taps, errors, side_on_scene, taps_array, whitened_eigenvalues

EXACT_M = 1e-9
EXACT_RAD = 1e-9
START_NOISE_PX = 3.0  # the plain estimate from taps this noisy is the biased start
NOISE_PX = 1.5
NOISE_SAMPLES = 300
GAIN = 0.95  # the refined mean rotation error must be below this share of the plain one (0.88 here)
MC_SIGMA_PX = 0.3
MC_SAMPLES = 600
MC_TOLERANCE = 0.2  # whitened eigenvalues of 600 samples: within about +-12 %


def cases(left, right, count=5):
    """The rig's well-seen object and random well-conditioned rigs: (scene, ideal taps)."""
    scene = side_on_scene(left, right)
    found = [(scene, scene.taps())]
    rng = np.random.default_rng(5)
    while len(found) < count:
        scene = random_scene(rng)
        if well_conditioned(scene):
            found.append((scene, scene.taps()))
    return found


def biased_start(scene, taps, rng):
    """The plain estimate from noisy taps of the scene: off by degrees and millimetres."""
    exact = taps_array(taps)
    while True:
        try:
            return estimate_pose(
                scene.left, scene.right, as_taps(exact + rng.normal(0, START_NOISE_PX, 12))
            )
        except DegenerateTaps:
            continue


def rotation_error(estimate, rotation) -> float:
    return Rotation.from_matrix(rotation.T @ estimate.rotation).magnitude()


def test_ideal_taps_give_the_truth_exactly_from_a_biased_start(left, right):
    rng = np.random.default_rng(1)
    for scene, taps in cases(left, right):
        start = biased_start(scene, taps, rng)
        assert rotation_error(start, scene.rotation) > 1e-3  # the start is off
        refined = refine_pose(scene.left, scene.right, taps, initial=start)
        assert np.linalg.norm(refined.position - scene.origin) < EXACT_M
        assert rotation_error(refined, scene.rotation) < EXACT_RAD
        views = view_taps(scene.left, scene.right, taps)
        assert np.abs(residuals(views, refined.position, refined.rotation)).max() < 1e-6


def test_the_refined_pose_reprojects_onto_the_taps_through_opencv(left, right):
    """An oracle apart from the refinement's formulas: cv2.projectPoints of the refined
    origin lands on T, and the projected axis (a curve, with the lens) passes through
    X and Y."""
    rng = np.random.default_rng(2)
    for scene, taps in cases(left, right):
        refined = refine_pose(scene.left, scene.right, taps, initial=biased_start(scene, taps, rng))
        for camera, image in ((scene.left, taps.left), (scene.right, taps.right)):
            np.testing.assert_allclose(camera.project(refined.position)[0], image.t, atol=1e-6)
            for axis, tap in ((0, image.x), (1, image.y)):
                n = refined.rotation[:, axis]

                def gap(s, camera=camera, origin=refined.position, n=n, tap=tap):
                    return np.linalg.norm(camera.project(origin + s * n)[0] - tap)

                nearest = minimize_scalar(
                    gap, bounds=(0.0, 0.5), method="bounded", options={"xatol": 1e-12}
                )
                assert nearest.fun < 1e-5, (axis, nearest.fun)


def test_under_noise_the_refined_estimate_is_closer_than_the_plain_one(left, right):
    scene = side_on_scene(left, right)
    exact = taps_array(scene.taps())
    rng = np.random.default_rng(4)
    plain, refined = [], []
    while len(plain) < NOISE_SAMPLES:
        taps = as_taps(exact + rng.normal(0.0, NOISE_PX, 12))
        try:
            start = estimate_pose(left, right, taps)
        except DegenerateTaps:
            continue
        better = refine_pose(left, right, taps, initial=start)
        plain.append(np.abs(errors(start, scene.origin, scene.rotation)))
        refined.append(np.abs(errors(better, scene.origin, scene.rotation)))
    plain, refined = np.array(plain), np.array(refined)
    position = (
        np.linalg.norm(refined[:, :3], axis=1).mean() / np.linalg.norm(plain[:, :3], axis=1).mean()
    )
    rotation = (
        np.linalg.norm(refined[:, 3:], axis=1).mean() / np.linalg.norm(plain[:, 3:], axis=1).mean()
    )
    assert rotation < GAIN, rotation
    assert position < 1.0, position  # T* gains little: it has 4 coordinates for 3 already


def test_the_covariance_agrees_with_monte_carlo_through_the_refinement(left, right):
    rng = np.random.default_rng(6)
    config = EstimationConfig(tap_sigma_px=MC_SIGMA_PX)
    for scene, taps in cases(left, right, count=2):
        predicted = refine_pose(scene.left, scene.right, taps, config).uncertainty
        exact = taps_array(taps)
        samples = []
        for _ in range(MC_SAMPLES):
            noisy = as_taps(exact + rng.normal(0.0, MC_SIGMA_PX, 12))
            estimate = refine_pose(scene.left, scene.right, noisy, config)
            samples.append(errors(estimate, scene.origin, scene.rotation))
        sampled = np.cov(np.array(samples).T)
        for part, cov in (
            (slice(0, 3), predicted.position_cov_m2),
            (slice(3, 6), predicted.rotation_cov_rad2),
        ):
            ratios = whitened_eigenvalues(sampled[part, part], cov)
            assert np.all(np.abs(ratios - 1.0) < MC_TOLERANCE), (part, ratios)


def extra_taps(scene, lengths=(0.1,)) -> tuple[AxisTaps, AxisTaps]:
    """More points on both axes, at ``lengths`` m from T, in each image."""
    extras = []
    for camera in (scene.left, scene.right):
        points = {
            axis: [scene.origin + s * scene.rotation[:, axis] for s in lengths] for axis in (0, 1)
        }
        extras.append(
            AxisTaps(
                *(tuple(map(tuple, camera.project(np.array(points[a])).tolist())) for a in (0, 1))
            )
        )
    return tuple(extras)


def test_extra_taps_along_the_axes_shrink_the_bounds(left, right):
    for scene, taps in cases(left, right, count=3):
        three = refine_pose(scene.left, scene.right, taps).uncertainty.axis_95_rad
        left_extra, right_extra = extra_taps(scene, (0.05, 0.12))
        more = Taps(taps.left, taps.right, left_extra, right_extra)
        refined = refine_pose(scene.left, scene.right, more)
        assert np.linalg.norm(refined.position - scene.origin) < EXACT_M
        assert rotation_error(refined, scene.rotation) < EXACT_RAD
        bounds = refined.uncertainty.axis_95_rad
        assert np.all(bounds <= three * (1 + 1e-9))
        assert bounds.max() < 0.95 * three.max(), (bounds, three)
        assert refined.uncertainty.jacobian.shape == (6, 2 * 14)  # 7 taps per view


def test_three_tap_taps_still_work_and_a_wide_bound_is_refused_naming_a_tap(left, right):
    scene = side_on_scene(left, right)
    ideal = scene.taps()
    taps = Taps(ideal.left, ideal.right)
    estimate = checked_refined(left, right, taps)
    assert estimate.uncertainty.tap_keys[0] == ("left", "t")
    with pytest.raises(DegenerateTaps) as refused:
        checked_refined(left, right, taps, EstimationConfig(max_rotation_bound_deg=0.01))
    assert len(refused.value.redo) == 1
