"""Every bad set of taps is refused with DegenerateTaps naming the problem; inputs untouched."""

import copy
import dataclasses
import math

import numpy as np
import pytest

from backend.vision import Camera, DegenerateTaps, EstimationConfig, ImageTaps, Taps, estimate_pose

from .scenes import Scene, unit

TARGET_M = np.array([1.25, 0.08, -0.55])
AXIS_M = 0.1


def scene_taps(left, right, rotation, origin=TARGET_M) -> Taps:
    return Scene(left, right, origin, rotation, (AXIS_M,) * 4).taps()


def frame(n_x, n_y) -> np.ndarray:
    n_x = unit(np.asarray(n_x, float))
    n_y = unit(np.asarray(n_y, float) - (np.asarray(n_y, float) @ n_x) * n_x)
    return np.column_stack([n_x, n_y, np.cross(n_x, n_y)])


@pytest.fixture
def good(left, right) -> Taps:
    return scene_taps(left, right, frame([0.3, 0.2, -0.9], [0.1, 1.0, 0.2]))


def replace(taps: Taps, side: str, name: str, pixel) -> Taps:
    image = getattr(taps, side)._replace(**{name: pixel})
    return dataclasses.replace(taps, **{side: image})


def test_the_reference_taps_are_valid(left, right, good):
    estimate = estimate_pose(left, right, good)
    assert np.all(np.isfinite(estimate.position))
    assert np.allclose(estimate.rotation.T @ estimate.rotation, np.eye(3), atol=1e-9)


@pytest.mark.parametrize(
    ("side", "name", "pixel", "words"),
    [
        ("left", "t", (math.nan, 100.0), "left tap T is not finite"),
        ("right", "y", (100.0, math.inf), "right tap Y is not finite"),
        (
            "left",
            "x",
            (640.0, 100.0),
            r"left tap X at \(640.0, 100.0\) px lies outside the 640x480",
        ),
        ("right", "t", (10.0, -1.0), "v in \\[-0.5, 479.5\\]"),
        ("left", "x", ("a", 1.0), "must be a pair of numbers"),
        ("left", "y", (1.0, 2.0, 3.0), "must be a pair of numbers"),
    ],
)
def test_bad_pixels(left, right, good, side, name, pixel, words):
    with pytest.raises(DegenerateTaps, match=words):
        estimate_pose(left, right, replace(good, side, name, pixel))


def test_a_wrong_number_of_taps(left, right, good):
    with pytest.raises(DegenerateTaps, match="the right taps must be three"):
        estimate_pose(left, right, Taps(good.left, good.right[:2]))


@pytest.mark.parametrize(("side", "name"), [("left", "x"), ("right", "y")])
def test_x_or_y_too_close_to_t(left, right, good, side, name):
    t = getattr(good, side).t
    taps = replace(good, side, name, (t[0] + 2.0, t[1]))
    with pytest.raises(DegenerateTaps, match=f"{side} image: {name.upper()} is 2.0 px from T"):
        estimate_pose(left, right, taps)


def test_nearly_parallel_rays(left):
    # A second camera 1 cm beside the first sees T from 0.2 deg away.
    beside = Camera.from_arrays(
        left.K, left.dist, left.R, left.centre + np.array([0, 0.01, 0]), 640, 480
    )
    taps = scene_taps(left, beside, frame([0.3, 0.2, -0.9], [0.1, 1.0, 0.2]))
    with pytest.raises(DegenerateTaps, match=r"nearly parallel \(0\.\d\d deg, at least 1.0 deg"):
        estimate_pose(left, beside, taps)


def test_rays_meeting_behind_the_cameras():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    forward = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # looking along base +x
    one = Camera.from_arrays(K, np.zeros(5), forward, [0, 0.35, 0], 640, 480)
    two = Camera.from_arrays(K, np.zeros(5), forward, [0, -0.35, 0], 640, 480)
    # Camera one's ray turns left (+y, image left), camera two's right: they diverge.
    taps = Taps(
        ImageTaps((200.0, 239.5), (200.0, 150.0), (150.0, 239.5)),
        ImageTaps((440.0, 239.5), (440.0, 150.0), (490.0, 239.5)),
    )
    with pytest.raises(DegenerateTaps, match="meet behind the left camera"):
        estimate_pose(one, two, taps)


def test_ray_gap_above_the_limit(left, right, good):
    # The whole right image 20 px lower: off the epipolar lines, otherwise consistent.
    shifted = ImageTaps(*((u, v + 20.0) for u, v in good.right))
    taps = dataclasses.replace(good, right=shifted)
    with pytest.raises(DegenerateTaps, match=r"miss each other by \d+\.\d mm \(limit 50.0 mm\)"):
        estimate_pose(left, right, taps)
    loose = EstimationConfig(max_ray_gap_m=1.0)
    assert estimate_pose(left, right, taps, loose).ray_gap_m > 0.05


def baseline_frames(left, right):
    """Unit vectors along the baseline, across it in the epipolar plane of T, and normal."""
    baseline = unit(left.centre - right.centre)
    normal = unit(np.cross(baseline, TARGET_M - left.centre))
    return baseline, np.cross(normal, baseline), normal


@pytest.mark.parametrize(("axis", "name"), [(0, "X"), (1, "Y")])
def test_one_axis_along_the_baseline_is_refused_without_recovery(left, right, axis, name):
    baseline, _, normal = baseline_frames(left, right)
    generic = unit(normal + np.cross(normal, baseline))  # across the baseline, out of plane
    rotation = frame(baseline, generic) if axis == 0 else frame(generic, baseline)
    strict = EstimationConfig(recover_weak_axis=False)
    with pytest.raises(DegenerateTaps, match=f"planes through T and {name} meet at 0.00 deg"):
        estimate_pose(left, right, scene_taps(left, right, rotation), strict)


def test_both_axes_in_the_epipolar_plane(left, right):
    baseline, across, _ = baseline_frames(left, right)
    taps = scene_taps(left, right, frame(baseline, across))
    with pytest.raises(DegenerateTaps, match=r"X meet at 0.00 deg \(and those of Y at 0.00 deg\)"):
        estimate_pose(left, right, taps)


def test_a_weak_axis_cannot_be_recovered_against_the_epipolar_normal(left, right):
    baseline, _, normal = baseline_frames(left, right)
    taps = scene_taps(left, right, frame(normal, baseline))
    with pytest.raises(DegenerateTaps, match="normal \\(Y\\) axis cannot be recovered"):
        estimate_pose(left, right, taps)


def test_sign_without_evidence_in_either_camera(left, right, good):
    strict = EstimationConfig(min_sign_evidence_px=1000.0)
    with pytest.raises(DegenerateTaps, match="almost along both cameras' lines of sight"):
        estimate_pose(left, right, good, strict)
    assert estimate_pose(
        left, right, good, EstimationConfig(sign_rule="paper", min_sign_evidence_px=1000.0)
    ).sign_ambiguous_x


def test_cameras_confidently_disagreeing_on_a_sign(left, right, good):
    t, x = np.array(good.right.t), np.array(good.right.x)
    taps = replace(good, "right", "x", tuple(t - (x - t)))  # X on the other side of T
    with pytest.raises(DegenerateTaps, match="cameras disagree on the direction of the approach"):
        estimate_pose(left, right, taps)


def test_x_and_y_on_the_same_axis(left, right, good):
    taps = Taps(good.left._replace(y=good.left.x), good.right._replace(y=good.right.x))
    with pytest.raises(DegenerateTaps, match=r"0.0 deg apart, less than 45.0 deg"):
        estimate_pose(left, right, taps)


def test_config_is_validated():
    with pytest.raises(ValueError, match="sign_rule must be one of"):
        EstimationConfig(sign_rule="camera1")
    with pytest.raises(ValueError, match="max_ray_gap_m must be a finite number >= 0"):
        EstimationConfig(max_ray_gap_m=-1.0)


def test_estimation_never_mutates_its_inputs(left, right, good):
    lists = Taps(*(ImageTaps(*([*p] for p in image)) for image in (good.left, good.right)))
    before = copy.deepcopy(lists)
    arrays = [a.copy() for a in (left.K, left.dist, left.R, left.centre)]
    config = EstimationConfig()
    estimate_pose(left, right, lists, config)
    assert lists == before
    assert config == EstimationConfig()
    for array, copy_ in zip((left.K, left.dist, left.R, left.centre), arrays, strict=True):
        np.testing.assert_array_equal(array, copy_)


def test_degenerate_taps_is_a_value_error():
    assert issubclass(DegenerateTaps, ValueError)
