"""check_path against a dense sweep: the clearance at many more postures along the same
joint path, spaced by the test's own bound on how far any point of the arm can move."""

import math

import numpy as np
import pytest

from backend.collision import PathVerdict
from backend.collision.path import RESOLUTION_M

from .conftest import JAW_TRAVEL_M, Q_BOOT, random_postures

PATHS = 200
MARGIN_M = 0.04  # obstacle pairs
SELF_MARGIN_M = 0.015  # pairs of arm solids
SWEEP_STEP_M = 0.008
"""Dense samples are spaced so that no point of an arm solid moves more than this from
one to the next; so a pair's distance changes by at most twice half of it between a
posture and the nearest sample (both solids may move): SWEEP_STEP_M in all."""
COAL_EPS_M = 1e-6
MAX_STEP_RAD = 0.3  # a random path's joints end up to this far from where they start
WIGGLE_RAD = 0.08  # and bow out by up to this on the way
START_SPARE_M = 0.01  # paths start this clear of their margins (else refused at once)


def arm_reach_bound(robot) -> float:
    """No point of an arm solid is further than this (m) from the origin of any joint
    upstream of it: along the chain from that joint the link offsets add up to at most
    their sum (triangle inequality), the jaw's travel adds its stroke, and the solid's
    own points lie within the distance of its farthest corner from its link frame. A
    joint turn by a then moves every point by at most a times this."""
    links = sum(math.dist(j.origin.xyz, (0, 0, 0)) for j in robot.joints if j.type != "prismatic")
    stroke = max(j.upper - j.lower for j in robot.joints if j.type == "prismatic")
    corners = []
    for c in robot.collisions:
        half = (
            np.array(c.size if c.shape == "box" else (c.size[0] * 2, c.size[0] * 2, c.size[-1])) / 2
        )
        corners.append(math.dist(c.origin.xyz, (0, 0, 0)) + float(np.linalg.norm(half)))
    return links + stroke + max(corners)


def random_path(kin, rng, start):
    end = np.clip(start + rng.uniform(-MAX_STEP_RAD, MAX_STEP_RAD, kin.n), kin.lower, kin.upper)
    bow = rng.uniform(-WIGGLE_RAD, WIGGLE_RAD, kin.n)
    rows = int(rng.integers(8, 60))
    s = np.linspace(0.0, 1.0, rows)[:, None]
    smooth = s * s * (3 - 2 * s)
    q_rows = start + (end - start) * smooth + bow * np.sin(np.pi * s)
    q_rows = np.clip(q_rows, np.where(kin.continuous, -10, kin.lower), kin.upper)
    return q_rows, np.linspace(0.0, float(rng.uniform(2.0, 12.0)), rows)


def spare(model, q, jaw):
    """The smallest distance less its margin over the pairs at a posture (inf when every
    pair is further than the largest margin + resolution + sweep step: all the test
    looks at)."""
    near = model.pairs_within(q, jaw, max(MARGIN_M, SELF_MARGIN_M) + RESOLUTION_M + SWEEP_STEP_M)
    obstacles = set(model.obstacles)
    values = [p.distance_m - (MARGIN_M if p.other in obstacles else SELF_MARGIN_M) for p in near]
    return min(values, default=math.inf)


def sweep(model, q_rows, times, jaw, reach, until_s=math.inf):
    """(time, spare) at dense samples of the path up to `until_s`."""
    samples = []
    for k in range(len(q_rows) - 1):
        if times[k] > until_s:
            break
        step = np.abs(q_rows[k + 1] - q_rows[k]).sum() * reach
        count = max(1, math.ceil(step / SWEEP_STEP_M))
        for f in np.arange(count) / count:
            q = q_rows[k] + f * (q_rows[k + 1] - q_rows[k])
            samples.append((times[k] + f * (times[k + 1] - times[k]), spare(model, q, jaw)))
    samples.append((times[-1], spare(model, q_rows[-1], jaw)))
    return samples


def clear_start(model, kin, rng, jaw):
    while True:
        q = random_postures(kin, rng, 1)[0]
        if spare(model, q, jaw) >= START_SPARE_M:
            return q


def test_verdicts_agree_with_a_dense_sweep(model, robot, kin):
    """A passed path has no dense sample inside a margin. A refused one is refused at a
    posture within the check's resolution of a margin; no dense sample before it is
    inside a margin, and the sample nearest it is within the resolution plus the sweep
    step (the two postures are at most a sweep step apart in travel)."""
    reach = arm_reach_bound(robot)
    rng = np.random.default_rng(11)
    verdicts = {True: 0, False: 0}
    for _ in range(PATHS):
        jaw = float(rng.uniform(*JAW_TRAVEL_M))
        q_rows, times = random_path(kin, rng, clear_start(model, kin, rng, jaw))
        verdict = model.check_path(q_rows, times, MARGIN_M, jaw, self_clearance_m=SELF_MARGIN_M)
        verdicts[verdict.ok] += 1
        if verdict.ok:
            samples = sweep(model, q_rows, times, jaw, reach)
            assert min(v for _, v in samples) >= -COAL_EPS_M, (q_rows, jaw)
            continue
        samples = sweep(model, q_rows, times, jaw, reach, until_s=verdict.time_s)
        before = [v for t, v in samples if t < verdict.time_s]
        assert min(before, default=math.inf) >= -COAL_EPS_M, (q_rows, jaw, verdict)
        closest = min(samples, key=lambda tv: abs(tv[0] - verdict.time_s))[1]
        assert closest <= RESOLUTION_M + SWEEP_STEP_M, (q_rows, jaw, verdict)
    assert min(verdicts.values()) >= PATHS // 5, verdicts


def interpolate(q_rows, times, t):
    return np.array([np.interp(t, times, q_rows[:, i]) for i in range(q_rows.shape[1])])


def test_a_refusal_names_the_pair_and_where(model, kin):
    """The shoulder pitching the forearm down into the crate: refused on the way, with the
    clearance the model measures at the reported time."""
    q_rows = np.linspace([0.37, -0.1, -0.9, 0.6, 0.0, 0.0], [0.37, 0.6, -0.9, 0.6, 0.0, 0.0], 40)
    times = np.linspace(0.0, 8.0, 40)
    verdict = model.check_path(q_rows, times, MARGIN_M, 0.0, self_clearance_m=SELF_MARGIN_M)
    assert not verdict.ok
    assert 0.0 < verdict.fraction < 1.0
    assert verdict.time_s == pytest.approx(verdict.fraction * 8.0)
    q = interpolate(q_rows, times, verdict.time_s)
    pair = next(
        p
        for p in model.pairs_within(q, 0.0, 1.0)
        if (p.body, p.other) == (verdict.body, verdict.other)
    )
    assert verdict.clearance_mm == pytest.approx(pair.distance_m * 1000, abs=1e-6)
    assert verdict.clearance_mm < (MARGIN_M + RESOLUTION_M) * 1000


def test_a_clear_path_passes_and_a_still_one_is_one_posture(model, kin):
    still = np.tile(Q_BOOT, (5, 1))
    verdict = model.check_path(still, np.linspace(0, 1, 5), 0.02, 0.0)
    assert verdict == PathVerdict(True, postures=2)
    single = model.check_path(Q_BOOT[None], [0.0], 0.02, 0.0)
    assert single.ok and single.postures == 1


def test_path_arguments_are_checked(model, kin):
    rows = np.tile(Q_BOOT, (3, 1))
    with pytest.raises(ValueError, match="times must have one entry per row"):
        model.check_path(rows, [0.0, 1.0], 0.02)
    with pytest.raises(ValueError, match="must not decrease"):
        model.check_path(rows, [0.0, 2.0, 1.0], 0.02)
    with pytest.raises(ValueError, match=r"\(rows, 6\)"):
        model.check_path(rows[:, :5], [0.0, 1.0, 2.0], 0.02)
    with pytest.raises(ValueError, match="resolution_m"):
        model.check_path(rows, [0.0, 1.0, 2.0], 0.02, resolution_m=0.0)
