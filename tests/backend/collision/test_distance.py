"""The nearest pair at a posture against the brute-force oracle (oracle.py), over random
postures of the whole joint range in the default scene with extra solids near the arm."""

import numpy as np

from .conftest import JAW_TRAVEL_M, random_postures
from .oracle import BruteForce

POSTURES = 1000
COAL_EPS_M = 1e-6  # coal's GJK tolerance: the model may be that much off the true value
NEAR_M = 0.05  # the comparison matters where the nearest pair is close ...
MIN_NEAR_SHARE = 0.1  # ... so that many postures must be
MIN_OVERLAP_SHARE = 0.02  # and some in contact


def test_nearest_pair_agrees_with_brute_force(model, robot, scene, kin):
    """The oracle never reads less than the model (a sampled distance is at least the
    true one; below a half-space both read the depth), and never more than its covering
    radius above it. Where solids overlap coal gives the negative depth and the oracle 0
    (or, below a half-space, the depth): hence the model's value clipped at 0 above."""
    oracle = BruteForce(robot, scene)
    rng = np.random.default_rng(7)
    postures = random_postures(kin, rng, POSTURES)
    jaws = rng.uniform(*JAW_TRAVEL_M, size=POSTURES)
    near = overlapping = 0
    for q, jaw in zip(postures, jaws, strict=True):
        nearest = model.clearance(q, jaw)
        brute, pair = oracle.clearance(q, jaw, model.pairs)
        assert brute >= nearest.distance_m - COAL_EPS_M, (q, jaw, nearest, brute, pair)
        assert brute <= max(nearest.distance_m, 0.0) + oracle.resolution_m, (
            q,
            jaw,
            nearest,
            brute,
            pair,
        )
        near += 0.0 < nearest.distance_m < NEAR_M
        overlapping += nearest.distance_m <= 0.0
    assert near >= MIN_NEAR_SHARE * POSTURES
    assert overlapping >= MIN_OVERLAP_SHARE * POSTURES


def test_nearest_per_body_is_each_solids_nearest_pair(model, kin):
    rng = np.random.default_rng(12)
    bodies = set(model.bodies)
    for q in random_postures(kin, rng, 50):
        within = model.pairs_within(q, 0.02, 0.3)
        nearest = model.nearest_per_body(q, 0.02, 0.3)
        for body in bodies:
            mine = [p for p in within if body in (p.body, p.other)]
            if not mine:
                assert body not in nearest
                continue
            best = min(mine, key=lambda p: p.distance_m)
            seen = nearest[body]
            assert seen.body == body and seen.distance_m == best.distance_m
            assert {seen.body, seen.other} == {best.body, best.other}
            np.testing.assert_array_equal(
                seen.body_point, best.body_point if best.body == body else best.other_point
            )
