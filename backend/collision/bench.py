"""Timing figures of the collision model: benchmarks, never test assertions
(docs/benchmarks.md).

The scene comes from the caller: `uw3hil bench --only collision` (rig/bench/collision.py)
passes the emulated world's configured scene, which backend code does not import. Inputs
are made before timing starts, so only the measured call is inside the perf_counter
window.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.assist import check_path as ik_check_path
from backend.config import BackendConfig
from backend.ik import WdlsSolver
from backend.ik.sampling import random_configuration
from backend.kinematics import ArmKinematics
from backend.planning import CartesianQuintic
from protocol.config import load_section, shipped

from .model import CollisionModel
from .scene import Obstacle

Q_HOME_RAD = np.radians(shipped("emulator.initial_positions_deg")())
"""Where the benchmark's path starts: the rig's boot posture."""
SAMPLE_MARGIN_RAD = 0.05  # random postures keep this far inside the joint limits
JAW_M = 0.02  # the fingers half open: 40 mm between them
PATH_CLEARANCE_M = 0.05
"""The path check's margin to obstacles in the benchmark (no margin is configured yet)."""
PATH_SELF_CLEARANCE_M = 0.02
"""... and between arm solids: the fingers pass 39 mm from the wrist yaw link at rest."""
RETIME_ATTEMPTS = 6  # as the planner: a path too fast for a joint is stretched


@dataclass(frozen=True)
class AssistedPath:
    """A Cartesian quintic run through the pre-motion check's IK: its joint rows."""

    q_rows: np.ndarray
    times: np.ndarray
    duration_s: float


def assisted_path(
    goal: np.ndarray, q_start: Sequence[float] = Q_HOME_RAD, config: BackendConfig | None = None
) -> AssistedPath:
    """The joint path of an assisted motion from `q_start` to a TCP goal (4x4, base
    frame), planned and checked as the backend plans one (`backend.assist`), with the
    rig's configured planner. Raises RuntimeError if the pre-motion check refuses it."""
    config = config or load_section("backend", BackendConfig)
    kinematics = ArmKinematics.from_urdf()
    solver = WdlsSolver(kinematics)
    margin = math.radians(config.soft_limit_margin_deg)
    lower, upper = kinematics.lower + margin, kinematics.upper - margin
    planner, start = config.planner, np.asarray(q_start, dtype=float)
    min_duration = planner.min_duration_s
    for _ in range(RETIME_ATTEMPTS):
        path = CartesianQuintic.plan(
            kinematics.fk(start),
            goal,
            planner.average_speed_m_s,
            math.radians(planner.average_rate_deg_s),
            min_duration,
        )
        check = ik_check_path(path, start, solver, kinematics, lower, upper, planner)
        if check.ok:
            return AssistedPath(check.q_path, check.times, path.duration)
        if check.speed_ratio is None:
            break
        min_duration = path.duration * check.speed_ratio * 1.5
    raise RuntimeError(f"the benchmark's path is refused: {check.reason}")


def bench_min_distance(obstacles: Sequence[Obstacle], n: int = 2000, seed: int = 0) -> float:
    """Median time (us) of one full `clearance` query (the arm against the scene and
    itself) at n random postures within the joint limits."""
    model = CollisionModel(obstacles)
    rng = np.random.default_rng(seed)
    postures = [random_configuration(model.kinematics, rng, SAMPLE_MARGIN_RAD) for _ in range(n)]
    for q in postures[:50]:  # warm caches and lazy imports outside the window
        model.clearance(q, JAW_M)
    times = []
    clock = time.perf_counter
    for q in postures:
        start = clock()
        model.clearance(q, JAW_M)
        times.append(clock() - start)
    return statistics.median(times) * 1e6


def bench_path_check(
    obstacles: Sequence[Obstacle], path: AssistedPath, runs: int = 50
) -> tuple[float, object]:
    """(median ms of `check_path` on the path, its verdict) over `runs` runs."""
    model = CollisionModel(obstacles)

    def check():
        return model.check_path(
            path.q_rows,
            path.times,
            PATH_CLEARANCE_M,
            JAW_M,
            self_clearance_m=PATH_SELF_CLEARANCE_M,
        )

    verdict = check()  # and warm up
    times = []
    clock = time.perf_counter
    for _ in range(runs):
        start = clock()
        check()
        times.append(clock() - start)
    return statistics.median(times) * 1e3, verdict
