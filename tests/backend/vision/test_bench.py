"""The estimation benchmark runs on valid taps (timing figures are never asserted)."""

import numpy as np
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


def test_bench_uncertainty_times_the_uncertainty(monkeypatch):
    import backend.vision.bench as bench

    ticks = iter(range(0, 10**9, 1000))
    monkeypatch.setattr(bench.time, "perf_counter_ns", lambda: next(ticks))
    calls = []
    real = bench.pose_uncertainty
    monkeypatch.setattr(bench, "pose_uncertainty", lambda *a: calls.append(1) or real(*a))
    assert bench.bench_uncertainty(n=3) == 1.0
    assert len(calls) == 3 + 3


def test_bench_refined_times_the_refinement_in_ms(monkeypatch):
    import backend.vision.bench as bench

    ticks = iter(range(0, 10**9, 1000))
    monkeypatch.setattr(bench.time, "perf_counter_ns", lambda: next(ticks))
    calls = []
    real = bench.refine_pose
    monkeypatch.setattr(bench, "refine_pose", lambda *a: calls.append(1) or real(*a))
    assert bench.bench_refined(n=3) == 1e-3
    assert len(calls) == 3 + 3


def test_bench_checked_times_the_backends_estimate_in_ms(monkeypatch):
    import backend.vision.bench as bench

    ticks = iter(range(0, 10**9, 1000))
    monkeypatch.setattr(bench.time, "perf_counter_ns", lambda: next(ticks))
    calls = []
    real = bench.checked_refined
    monkeypatch.setattr(bench, "checked_refined", lambda *a: calls.append(1) or real(*a))
    assert bench.bench_checked(n=3) == 1e-3
    assert len(calls) == 3 + 3
