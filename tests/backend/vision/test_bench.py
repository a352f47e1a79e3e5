"""The estimation benchmark runs on valid taps (timing figures are never asserted)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.vision import estimate_pose
from backend.vision.bench import (
    BENCH_POSITION_M,
    BENCH_ROTATION_XYZ_DEG,
    bench_estimate,
    bench_taps,
)

POSITION_TOL_M = 1e-6
ROTATION_TOL = 1e-6


def test_bench_taps_recover_the_bench_target(left, right):
    estimate = estimate_pose(left, right, bench_taps(left, right))
    np.testing.assert_allclose(estimate.position, BENCH_POSITION_M, atol=POSITION_TOL_M)
    truth = Rotation.from_euler("xyz", BENCH_ROTATION_XYZ_DEG, degrees=True).as_matrix()
    np.testing.assert_allclose(estimate.rotation, truth, atol=ROTATION_TOL)


def test_bench_estimate_times_every_call_it_makes(monkeypatch):
    """The figure is the median of one timing per estimate (after a warm-up): n calls
    timed, the median of their (here: fake) durations returned, in µs."""
    import backend.vision.bench as bench

    ticks = iter(range(0, 10**9, 1000))  # every clock read 1 µs after the last
    monkeypatch.setattr(bench.time, "perf_counter_ns", lambda: next(ticks))
    calls = []
    real = bench.estimate_pose
    monkeypatch.setattr(bench, "estimate_pose", lambda *a: calls.append(1) or real(*a))
    assert bench_estimate(n=7) == 1.0
    assert len(calls) == 7 + 7  # the warm-up, then the timed ones


@pytest.mark.parametrize(
    ("timer", "timed", "per_tick"),
    [
        ("bench_uncertainty", "pose_uncertainty", 1.0),  # µs
        ("bench_refined", "refine_pose", 1e-3),  # ms
        ("bench_checked", "checked_refined", 1e-3),  # ms
    ],
)
def test_each_vision_bench_times_its_own_call(monkeypatch, timer, timed, per_tick):
    import backend.vision.bench as bench

    ticks = iter(range(0, 10**9, 1000))
    monkeypatch.setattr(bench.time, "perf_counter_ns", lambda: next(ticks))
    calls = []
    real = getattr(bench, timed)
    monkeypatch.setattr(bench, timed, lambda *a: calls.append(1) or real(*a))
    assert getattr(bench, timer)(n=3) == per_tick
    assert len(calls) == 3 + 3
