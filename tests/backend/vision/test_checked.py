"""The backend's estimate (`checked.checked_pose`): the refinement started from more than
one pose where the plain estimate is unsure, and its refusals. Oracles: the scenes' own
geometry (OpenCV's projection of a known frame), and Monte Carlo over random rigs."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.vision import DegenerateTaps, EstimationConfig, checked_estimate
from backend.vision.checked import (
    SAME_FIT_CHI2,
    _check_unique,
    _keeps_sides,
    _reachable,
    checked_pose,
    checked_refined,
)
from backend.vision.refine import refine_pose, view_taps
from backend.vision.uncertainty import pose_uncertainty, refusal

from .montecarlo import outcomes
from .scenes import Scene, axis_errors_deg, random_scene, well_conditioned
from .test_coverage import judged, judged_by, summary
from .test_uncertainty import as_taps, side_on_scene, taps_array

EXACT_M = 1e-9
EXACT_DEG = 1e-7
BAD_START_DEG = 50.0  # the deliberately wrong start: turned this far about an axis
SEARCH = 400  # random scenes searched for the cases these tests need
CASES = 1000  # Monte Carlo cases at 2 px (the study reports 10,000 per noise level)
NOISE_PX = 2.0
COVERAGE, TOLERANCE = 0.95, 0.03
MAX_WIDE = 2  # accepted estimates more than 45 deg off, in CASES (the goal is none)


def turned(rotation: np.ndarray, axis: int, degrees: float) -> np.ndarray:
    return Rotation.from_rotvec(np.radians(degrees) * rotation[:, axis]).as_matrix() @ rotation


def unsure_scenes(count: int):
    """Well-conditioned random scenes whose plain estimate, from their exact taps, is
    refused under the default noise model (an axis the views fix too loosely)."""
    rng = np.random.default_rng(2026)
    found = []
    for _ in range(SEARCH):
        scene = random_scene(rng)
        if not well_conditioned(scene):
            continue
        try:
            checked_estimate(scene.left, scene.right, scene.taps())
        except DegenerateTaps:
            found.append(scene)
            if len(found) == count:
                break
    assert len(found) == count, f"only {len(found)} unsure scenes in {SEARCH}"
    return found


def test_the_fit_recovers_the_exact_pose_the_plain_estimate_is_unsure_of():
    for scene in unsure_scenes(5):
        estimate = checked_refined(scene.left, scene.right, scene.taps())
        assert np.linalg.norm(estimate.position - scene.origin) < EXACT_M
        assert axis_errors_deg(estimate.rotation, scene.rotation).max() < EXACT_DEG


def test_from_a_wrong_start_the_further_starts_find_the_pose_one_fit_alone_misses():
    missed = 0
    for scene in unsure_scenes(10):
        taps = scene.taps()
        plain = pose_uncertainty(scene.left, scene.right, taps)
        exact = refine_pose(scene.left, scene.right, taps)
        bad = replace(exact, rotation=turned(scene.rotation, 1, BAD_START_DEG))
        alone = refine_pose(scene.left, scene.right, taps, initial=bad)
        if axis_errors_deg(alone.rotation, scene.rotation).max() < 1.0:
            continue  # one fit already finds it from there: nothing to show on this scene
        missed += 1
        assert refusal(plain, EstimationConfig()) is not None  # so the further starts run
        estimate = checked_refined(scene.left, scene.right, taps, initial=bad, plain=plain)
        assert axis_errors_deg(estimate.rotation, scene.rotation).max() < EXACT_DEG
    assert missed >= 1, "no scene where a single fit from the wrong start goes astray"


def test_two_fits_explaining_the_taps_equally_well_are_refused_naming_the_axis(left, right):
    scene = side_on_scene(left, right)
    best = refine_pose(left, right, scene.taps())
    other = replace(best, rotation=turned(best.rotation, 1, 30.0))  # X (and Z) 30 deg off
    with pytest.raises(DegenerateTaps, match="two orientations fit the taps") as refused:
        _check_unique(best, [(1.0 + SAME_FIT_CHI2 / 2, other)], 1.0)
    assert "approach (X)" in str(refused.value)
    assert sorted(refused.value.redo) == [("left", "x"), ("right", "x")]
    # A worse fit, or the same orientation, leaves the best one alone.
    _check_unique(best, [(1.0 + 2 * SAME_FIT_CHI2, other)], 1.0)
    _check_unique(best, [(1.0, replace(best, rotation=turned(best.rotation, 1, 0.5)))], 1.0)


def plane_angles_deg(scene: Scene) -> np.ndarray:
    """For X and Y: the angle at which the two views' planes through the axis meet."""
    angles = []
    for k in (0, 1):
        m1, m2 = (
            np.cross(scene.origin - c.centre, scene.rotation[:, k])
            for c in (scene.left, scene.right)
        )
        angles.append(np.degrees(np.arctan2(np.linalg.norm(np.cross(m1, m2)), abs(m1 @ m2))))
    return np.array(angles)


def test_taps_that_fit_no_rigid_frame_are_refused_naming_a_tap():
    # Both axes seen well (their planes meet at 30 deg or more, cameras within 2.5 m), then
    # Y tapped 60 deg from X instead of 90: no rigid frame has both axes where tapped. Its
    # position can take up part of that (one of these five scenes fits within the noise).
    rng = np.random.default_rng(7)
    scenes = (random_scene(rng) for _ in range(SEARCH))
    seen_well = (s for s in scenes if well_conditioned(s) and plane_angles_deg(s).min() > 30.0)
    refused = 0
    for scene in (next(seen_well) for _ in range(5)):
        checked_refined(scene.left, scene.right, scene.taps())  # the true frame's taps fit
        skewed = scene.rotation.copy()
        skewed[:, 1] = turned(scene.rotation, 2, -30.0)[:, 1]
        taps = Scene(scene.left, scene.right, scene.origin, skewed, scene.lengths_m).taps()
        try:
            checked_refined(scene.left, scene.right, taps)
        except DegenerateTaps as error:
            if "do not fit one rigid frame" in str(error):
                assert len(error.redo) == 1 and error.redo[0][1] in "txy", error.redo
            else:
                assert "no orientation fits the taps" in str(error), error
                assert {key for _, key in error.redo} == {"x", "y"}, error.redo
            refused += 1
    assert refused >= 4, f"only {refused} of 5 skewed frames refused"


def test_a_fit_pointing_away_from_a_tap_is_not_kept(left, right):
    scene = side_on_scene(left, right)
    estimate = refine_pose(left, right, scene.taps())
    config = EstimationConfig()
    assert _keeps_sides(estimate.uncertainty, config)
    flipped = replace(
        estimate.uncertainty,
        sign_margin_px=tuple(
            tuple(-m for m in pair) for pair in estimate.uncertainty.sign_margin_px
        ),
    )
    assert not _keeps_sides(flipped, config)


def test_a_fit_that_puts_a_tap_past_its_axis_s_vanishing_point_is_not_kept(left, right):
    scene = side_on_scene(left, right)
    taps = scene.taps()
    views = view_taps(left, right, taps)
    estimate = refine_pose(left, right, taps)
    config = EstimationConfig()
    assert _reachable(views, estimate, config)
    # X turned to point half a degree off straight away from the left camera, leaning
    # towards the true X: its image there ends some 5 px from T (its vanishing point), and
    # the X tapped 14 px away cannot be on it.
    away = estimate.position - left.centre
    away /= np.linalg.norm(away)
    lean = estimate.rotation[:, 0] - (estimate.rotation[:, 0] @ away) * away
    x = away + np.tan(np.radians(0.5)) * lean / np.linalg.norm(lean)
    x /= np.linalg.norm(x)
    y = np.cross(estimate.rotation[:, 2], x)
    y /= np.linalg.norm(y)
    end_on = np.column_stack([x, y, np.cross(x, y)])
    assert not _reachable(views, replace(estimate, rotation=end_on), config)


def test_the_backend_estimate_is_the_refined_one_unless_turned_off(left, right):
    scene = side_on_scene(left, right)
    noisy = as_taps(taps_array(scene.taps()) + np.random.default_rng(5).normal(0.0, 1.0, 12))
    refined = checked_pose(left, right, noisy)
    plain = checked_pose(left, right, noisy, EstimationConfig(refine=False))
    assert np.allclose(refined.position, refine_pose(left, right, noisy).position)
    assert np.allclose(plain.position, checked_estimate(left, right, noisy).position)
    assert not np.allclose(refined.position, plain.position)


@pytest.mark.slow
def test_on_random_rigs_it_refuses_less_than_the_plain_rule_and_its_bounds_hold():
    plain = outcomes(judged, CASES, NOISE_PX, seed=14)
    cases = outcomes(functools.partial(judged_by, checked_refined), CASES, NOISE_PX, seed=14)
    shares, wide, report = summary(cases)
    refused = cases.count(None)
    print(f"refined, {NOISE_PX:g} px: {report}; the plain rule refused {plain.count(None)}")
    assert refused < 0.6 * plain.count(None), report
    assert np.all(np.abs(shares - COVERAGE) <= TOLERANCE), report
    assert wide <= MAX_WIDE, report
