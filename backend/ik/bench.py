"""Timing figures of the WDLS IK: benchmarks, never test assertions (docs/benchmarks.md).

`python -m backend.ik.bench` prints them. Inputs are drawn before timing starts, so only
the measured call is inside the perf_counter window.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from backend.kinematics import ArmKinematics
from protocol.config import shipped

from .sampling import random_configuration
from .wdls import WdlsSolver

Q_HOME_RAD = np.radians(shipped("emulator.initial_positions_deg")())
"""The one seed of bench_solve: the rig's boot posture, relaxed in front of the ROV."""
SAMPLE_MARGIN_RAD = 0.05
"""Random postures keep this far from the joint limits (and the stretched elbow at 0)."""
STEP_TARGET_OFFSET_M = 0.01
"""bench_step: the desired pose is a random posture's pose perturbed by about this much."""


def bench_step(n: int = 2000, seed: int = 0) -> float:
    """Median time (us) of one WdlsSolver.step at n random configurations.

    Each call sees a random posture, a desired pose near it (joint offsets of ~0.01 rad),
    a random desired twist and a random previous velocity within the limits: the work of
    one assist cycle (FK, Jacobian, weights, sigma_min, damping, solve, scaling).
    """
    kin = ArmKinematics.from_urdf()
    solver = WdlsSolver(kin)
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n):
        q = random_configuration(kin, rng, SAMPLE_MARGIN_RAD)
        T = kin.fk(q + rng.normal(scale=STEP_TARGET_OFFSET_M, size=kin.n))
        twist = rng.normal(scale=0.05, size=6)
        previous = rng.uniform(-1.0, 1.0, kin.n) * kin.velocity_limits
        cases.append((q, T, twist, previous))
    for case in cases[:50]:  # warm caches and lazy imports outside the window
        solver.step(*case)
    times = []
    clock = time.perf_counter
    for case in cases:
        start = clock()
        solver.step(*case)
        times.append(clock() - start)
    return statistics.median(times) * 1e6


def bench_solve(n: int = 200, seed: int = 0) -> tuple[float, float]:
    """(median us per solve, success rate) over n random reachable poses.

    Every solve starts from Q_HOME_RAD (never from the true posture), tolerance 1 mm and
    0.1 deg; the poses come from random postures SAMPLE_MARGIN_RAD inside the limits.
    """
    kin = ArmKinematics.from_urdf()
    solver = WdlsSolver(kin)
    solver.seed_table  # noqa: B018 - build the lazy restart table outside the window
    rng = np.random.default_rng(seed)
    goals = [kin.fk(random_configuration(kin, rng, SAMPLE_MARGIN_RAD)) for _ in range(n)]
    times = []
    successes = 0
    clock = time.perf_counter
    for T in goals:
        start = clock()
        result = solver.solve(
            T, Q_HOME_RAD, position_tolerance_m=1e-3, rotation_tolerance_rad=math.radians(0.1)
        )
        times.append(clock() - start)
        successes += result.success
    return statistics.median(times) * 1e6, successes / n


def main() -> None:
    """Print the figures (the CLI entry point of this module)."""
    step_us = bench_step()
    solve_us, rate = bench_solve()
    print(f"ik_step_us_p50 {step_us:.1f}")
    print(f"ik_solve_us_p50 {solve_us:.1f}")
    print(f"ik_solve_success_rate {rate:.3f}")


if __name__ == "__main__":
    main()
