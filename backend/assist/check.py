"""The pre-motion check: before any assisted motion starts, the whole planned path is run
through the same closed-loop WDLS IK the controller will use, from the arm's present
joint angles. A path that leaves the workspace, hits a soft joint limit, needs more than
a joint's speed, or passes a singularity is refused, with the joint, the limit and where
on the path."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.ik import WdlsSolver
from backend.kinematics import ArmKinematics
from backend.planning import CartesianQuintic

from ..config import PlannerConfig


@dataclass(frozen=True)
class CheckResult:
    ok: bool
    reason: str
    q_path: np.ndarray
    """Joint reference at every check step (rows), as far as the check got."""
    times: np.ndarray
    min_sigma: float
    max_error_m: float
    failed_at_s: float | None = None
    speed_ratio: float | None = None
    """When slowing the path down might cure the refusal (a joint's speed, or the IK
    falling behind): by how many times, at least."""


TRACKING_RETIME = 1.5  # the IK falls behind a fast path: try one this much slower


def _where(t: float, duration: float) -> str:
    return f"at {100 * t / duration:.0f} % of the path (t = {t:.1f} s of {duration:.1f} s)"


def check_path(
    path: CartesianQuintic,
    q_start: np.ndarray,
    solver: WdlsSolver,
    kinematics: ArmKinematics,
    soft_lower: np.ndarray,
    soft_upper: np.ndarray,
    config: PlannerConfig,
) -> CheckResult:
    dt = config.check_step_s
    steps = max(2, math.ceil(path.duration / dt) + 1)
    q = np.array(q_start, dtype=float)
    qdot = np.zeros(kinematics.n)
    rows, times = [q.copy()], [0.0]
    min_sigma, max_error = math.inf, 0.0

    def refuse(reason: str, t: float, speed_ratio: float | None = None) -> CheckResult:
        return CheckResult(
            False, reason, np.array(rows), np.array(times), min_sigma, max_error, t, speed_ratio
        )

    for k in range(1, steps):
        t = min(k * dt, path.duration)
        sample = path.sample(t)
        step = solver.step(q, sample.pose, sample.twist, qdot)
        if not math.isfinite(step.sigma_min):
            return refuse(
                f"the IK cannot continue (non-finite state) {_where(t, path.duration)}", t
            )
        min_sigma = min(min_sigma, step.sigma_min)
        if step.sigma_min < config.min_sigma:
            return refuse(
                f"the path passes near a singularity (sigma_min {step.sigma_min:.3f} < "
                f"{config.min_sigma:.3f}) {_where(t, path.duration)}",
                t,
            )
        if step.scale < 1.0 - 1e-9:  # the IK had to slow the whole step down
            i = int(np.argmax(np.abs(step.qdot) / kinematics.velocity_limits))
            return refuse(
                f"joint {i + 1} ({kinematics.names[i]}) would need "
                f"{math.degrees(abs(step.qdot[i]) / step.scale):.1f} deg/s, more than its "
                f"{math.degrees(kinematics.velocity_limits[i]):.1f} deg/s, "
                f"{_where(t, path.duration)}: lower the path speed",
                t,
                speed_ratio=1.0 / step.scale,
            )
        qdot = step.qdot
        q = q + qdot * dt
        outside = (q < soft_lower) | (q > soft_upper)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            name, bound = (
                ("lower", soft_lower[i]) if q[i] < soft_lower[i] else ("upper", soft_upper[i])
            )
            return refuse(
                f"joint {i + 1} ({kinematics.names[i]}) would pass its {name} soft "
                f"limit {math.degrees(bound):.1f} deg {_where(t, path.duration)}",
                t,
            )
        error = float(np.linalg.norm(kinematics.fk(q)[:3, 3] - sample.pose[:3, 3]))
        max_error = max(max_error, error)
        if error * 1000 > config.max_check_error_mm:
            return refuse(
                f"the arm cannot follow the path (error {error * 1000:.0f} mm > "
                f"{config.max_check_error_mm:.0f} mm) {_where(t, path.duration)}: "
                "the path leaves the workspace",
                t,
                speed_ratio=TRACKING_RETIME,
            )
        rows.append(q.copy())
        times.append(t)
    return CheckResult(True, "ok", np.array(rows), np.array(times), min_sigma, max_error)
