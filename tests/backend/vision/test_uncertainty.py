"""The estimate's uncertainty: its covariance against Monte Carlo through the estimator, its
Jacobian against plain differences of `estimate_pose` on pixels, its 95 % figures against
sampling, and the refusals it gives (an undecided direction, a wide bound)."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.vision import (
    DegenerateTaps,
    EstimationConfig,
    ImageTaps,
    Taps,
    checked_estimate,
    estimate_pose,
    pose_uncertainty,
)
from backend.vision.bench import bench_taps
from backend.vision.uncertainty import CHI2_3_95, axis_bound, radial_quantile
from rig.scenes import DEFAULT_OBJECT

from .scenes import Scene, random_scene, unit, well_conditioned

MC_SIGMA_PX = 0.3  # small enough that the estimator is linear over the noise
MC_SAMPLES = 2000
MC_LINEAR_DEG = 3.0  # random cases with every axis bound below this at MC_SIGMA_PX
# Whitened by the predicted covariance, the sampled one has eigenvalues near 1: with 2000
# samples of a 3-D Gaussian they lie within about +-10 %.
MC_EIGEN_TOLERANCE = 0.15
PIXEL_STEP = 1e-3  # px, for the central differences of the oracle
JACOBIAN_RTOL = 1e-3
QUANTILE_SAMPLES = 400_000
QUANTILE_RTOL = 0.005
MARGIN_PX = 5.0  # X this far from T along the axis: below 3 sigma of its noise at 1.5 px


def taps_array(taps: Taps) -> np.ndarray:
    return np.array([list(taps.left), list(taps.right)], dtype=float).reshape(12)


def as_taps(values: np.ndarray) -> Taps:
    images = np.asarray(values, dtype=float).reshape(2, 3, 2)
    return Taps(*(ImageTaps(*(tuple(p) for p in image.tolist())) for image in images))


def errors(estimate, position, rotation) -> np.ndarray:
    """[T* - T (m), rotation vector from the true frame to the estimated one (object frame,
    scipy)]: the quantities the covariance describes."""
    rotvec = Rotation.from_matrix(rotation.T @ estimate.rotation).as_rotvec()
    return np.concatenate([estimate.position - position, rotvec])


def side_on_scene(left, right) -> Scene:
    """The rig's default object (rig.scenes), which both cameras see well, tapped 0.2 m
    along its axes."""
    return Scene(left, right, DEFAULT_OBJECT[:3, 3], DEFAULT_OBJECT[:3, :3], (0.2,) * 4)


def fixed_cases(left, right):
    """(left, right, taps, position, rotation, noise px). On the rig's cameras: a
    well-seen object, and the bench target, whose normal's planes meet at 6 deg (the
    estimate is linear over less noise there); two random rigs whose estimates are within
    a few degrees at the Monte Carlo's noise."""
    rotation = Rotation.from_euler("xyz", (10.0, 20.0, 30.0), degrees=True).as_matrix()
    seen = side_on_scene(left, right)
    bench = (left, right, bench_taps(left, right), np.array([1.25, 0.08, -0.55]), rotation)
    cases = [(left, right, seen.taps(), seen.origin, seen.rotation, MC_SIGMA_PX)]
    cases.append((*bench, MC_SIGMA_PX / 3))
    rng = np.random.default_rng(7)
    config = EstimationConfig(tap_sigma_px=MC_SIGMA_PX)
    while len(cases) < 4:
        scene = random_scene(rng)
        if not well_conditioned(scene):
            continue
        bounds = pose_uncertainty(scene.left, scene.right, scene.taps(), config).axis_95_rad
        if np.degrees(bounds).max() < MC_LINEAR_DEG:
            case = (scene.left, scene.right, scene.taps(), scene.origin, scene.rotation)
            cases.append((*case, MC_SIGMA_PX))
    return cases


def whitened_eigenvalues(sampled: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    inverse_root = np.linalg.inv(np.linalg.cholesky(predicted))
    return np.linalg.eigvalsh(inverse_root @ sampled @ inverse_root.T)


def test_the_covariance_agrees_with_monte_carlo_through_the_estimator(left, right):
    rng = np.random.default_rng(3)
    for index, (one, two, taps, position, rotation, sigma) in enumerate(fixed_cases(left, right)):
        predicted = pose_uncertainty(one, two, taps, EstimationConfig(tap_sigma_px=sigma))
        exact = taps_array(taps)
        samples = []
        for _ in range(MC_SAMPLES):
            noisy = as_taps(exact + rng.normal(0.0, sigma, 12))
            samples.append(errors(estimate_pose(one, two, noisy), position, rotation))
        sampled = np.cov(np.array(samples).T)
        for part, cov in (
            (slice(0, 3), predicted.position_cov_m2),
            (slice(3, 6), predicted.rotation_cov_rad2),
        ):
            ratios = whitened_eigenvalues(sampled[part, part], cov)
            assert np.all(np.abs(ratios - 1.0) < MC_EIGEN_TOLERANCE), (index, part, ratios)


def test_the_jacobian_is_that_of_estimate_pose_on_pixels(left, right):
    """Central differences of the public estimator on the raw pixels (no undistortion
    Jacobian, no held choices) give the same matrix."""
    for one, two, taps, *_ in fixed_cases(left, right):
        jacobian = pose_uncertainty(one, two, taps).jacobian
        base = estimate_pose(one, two, taps)
        exact = taps_array(taps)
        columns = []
        for k in range(12):
            step = np.zeros(12)
            step[k] = PIXEL_STEP
            ahead, behind = (estimate_pose(one, two, as_taps(exact + s)) for s in (step, -step))
            ahead_error = errors(ahead, base.position, base.rotation)
            behind_error = errors(behind, base.position, base.rotation)
            columns.append((ahead_error - behind_error) / (2 * PIXEL_STEP))
        oracle = np.column_stack(columns)
        scale = np.abs(oracle).max(axis=1, keepdims=True)
        np.testing.assert_allclose(jacobian / scale, oracle / scale, atol=JACOBIAN_RTOL)


@pytest.mark.parametrize(("larger", "smaller"), [(1.0, 0.0), (1.0, 1.0), (1.0, 0.3), (4.0, 0.1)])
def test_the_radial_quantile_against_sampling(larger, smaller):
    rng = np.random.default_rng(11)
    z = rng.normal(size=(QUANTILE_SAMPLES, 2)) * np.sqrt([larger, smaller])
    sampled = np.quantile(np.linalg.norm(z, axis=1), 0.95)
    assert radial_quantile(larger, smaller) == pytest.approx(sampled, rel=QUANTILE_RTOL)


def test_the_radial_quantile_at_its_closed_forms():
    assert radial_quantile(1.0, 0.0) == pytest.approx(1.959964, rel=1e-5)  # |N(0, 1)|
    assert radial_quantile(1.0, 1.0) == pytest.approx(np.sqrt(-2 * np.log(0.05)), rel=1e-5)
    assert radial_quantile(0.0, 0.0) == 0.0


def test_an_axis_bound_is_the_error_across_that_axis():
    """Rotation about X alone moves Y and Z, never X."""
    cov = np.diag([0.01, 0.0, 0.0])
    assert axis_bound(cov, 0) == 0.0
    assert axis_bound(cov, 1) == pytest.approx(0.1 * 1.959964, rel=1e-5)
    assert axis_bound(cov, 2) == pytest.approx(0.1 * 1.959964, rel=1e-5)


def test_the_ellipsoid_is_the_covariance_scaled_to_95_percent(left, right):
    u = pose_uncertainty(left, right, bench_taps(left, right))
    axes, semi = u.position_95_axes, u.position_95_m
    np.testing.assert_allclose(axes.T @ axes, np.eye(3), atol=1e-9)
    assert np.all(np.diff(semi) <= 0.0)
    rebuilt = axes @ np.diag(semi**2 / CHI2_3_95) @ axes.T
    np.testing.assert_allclose(rebuilt, u.position_cov_m2, rtol=1e-9, atol=1e-15)


def test_the_covariance_scales_with_the_square_of_the_noise(left, right):
    taps = bench_taps(left, right)
    one = pose_uncertainty(left, right, taps, EstimationConfig(tap_sigma_px=1.0))
    three = pose_uncertainty(left, right, taps, EstimationConfig(tap_sigma_px=3.0))
    np.testing.assert_allclose(three.position_cov_m2, 9 * one.position_cov_m2, rtol=1e-12)
    np.testing.assert_allclose(three.axis_95_rad, 3 * one.axis_95_rad, rtol=1e-9)


# -- refusals -------------------------------------------------------------------------------------
def test_a_well_seen_object_is_accepted_with_its_uncertainty(left, right):
    taps = side_on_scene(left, right).taps()
    estimate = checked_estimate(left, right, taps)
    u = estimate.uncertainty
    assert u is not None and u.tap_sigma_px == EstimationConfig().tap_sigma_px
    assert np.degrees(u.axis_95_rad).max() < EstimationConfig().max_rotation_bound_deg
    plain = estimate_pose(left, right, taps)
    np.testing.assert_array_equal(estimate.pose, plain.pose)
    assert plain.uncertainty is None  # the plain estimate never pays for it


def toward_t(taps: Taps, side: str, key: str, distance_px: float) -> Taps:
    """The taps with ``key`` of ``side`` moved onto its line from T, ``distance_px`` from it."""
    image = getattr(taps, side)
    t, p = np.array(image.t), np.array(getattr(image, key))
    moved = image._replace(**{key: tuple(t + distance_px * unit(p - t))})
    return dataclasses.replace(taps, **{side: moved})


def test_an_x_too_near_t_in_both_views_leaves_its_direction_undecided(left, right):
    taps = side_on_scene(left, right).taps()
    for side in ("left", "right"):
        taps = toward_t(taps, side, "x", MARGIN_PX)
    estimate_pose(left, right, taps)  # the plain estimate takes it, and could be flipped
    with pytest.raises(DegenerateTaps, match=r"ambiguous direction of the approach \(X\) axis"):
        checked_estimate(left, right, taps)
    try:
        checked_estimate(left, right, taps)
    except DegenerateTaps as exc:
        assert "tap X further from T along the axis" in str(exc)
        assert {key for _, key in exc.redo} == {"x"} and len(exc.redo) == 2
    # Far enough in one view is enough: a flip there would only make the views disagree.
    far = toward_t(taps, "right", "x", 30.0)
    checked_estimate(left, right, far)


def test_more_noise_needs_a_larger_margin(left, right):
    taps = toward_t(side_on_scene(left, right).taps(), "left", "x", 12.0)
    taps = toward_t(taps, "right", "x", 12.0)
    checked_estimate(left, right, taps, EstimationConfig(tap_sigma_px=1.0))  # 4.2 px needed
    with pytest.raises(DegenerateTaps, match=r"needs 12\.7 px"):
        checked_estimate(left, right, taps, EstimationConfig(tap_sigma_px=3.0))


def test_an_axis_uncertain_beyond_the_limit_is_refused_naming_the_tap(left, right):
    taps = bench_taps(left, right)  # 0.1 m taps; the normal's planes meet at 6 deg
    bounds_only = EstimationConfig(min_plane_angle_sigma=0.0)
    words = r"(third \(Z = X x Y\)|normal \(Y\)) axis is uncertain to 46 deg"
    with pytest.raises(DegenerateTaps, match=words) as err:
        checked_estimate(left, right, taps, bounds_only)
    assert len(err.value.redo) == 1 and err.value.redo[0][1] in "txy"
    loose = dataclasses.replace(bounds_only, max_rotation_bound_deg=90.0)
    accepted = checked_estimate(left, right, taps, loose)
    assert np.degrees(accepted.uncertainty.axis_95_rad[1]) > 25.0


def test_planes_meeting_at_an_unsure_angle_are_refused(left, right):
    """The bench target's approach planes meet at 34 deg, uncertain by 14 deg at 1.5 px:
    the axis's error, as one over the sine of that angle, is not linear over the noise."""
    taps = bench_taps(left, right)
    u = pose_uncertainty(left, right, taps)
    angle, sd = u.plane_angles_rad[0], u.plane_angle_sd_rad[0]
    assert np.tan(angle) < 3.0 * sd
    with pytest.raises(DegenerateTaps, match=r"planes through T and X meet at 33.7 deg, uncertain"):
        checked_estimate(left, right, taps)
    quiet = EstimationConfig(tap_sigma_px=0.2, max_rotation_bound_deg=90.0)
    checked_estimate(left, right, taps, quiet)  # less noise: the angle is sure


def test_an_x_flipped_in_one_view_is_refused_with_both_to_redo(left, right):
    taps = side_on_scene(left, right).taps()
    t, x = np.array(taps.left.t), np.array(taps.left.x)
    flipped = dataclasses.replace(taps, left=taps.left._replace(x=tuple(2 * t - x)))
    with pytest.raises(DegenerateTaps, match="cameras disagree") as err:
        checked_estimate(left, right, flipped)
    assert sorted(err.value.redo) == [("left", "x"), ("right", "x")]
