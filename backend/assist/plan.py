"""Targets (paper eqs. 5-6) and checked plans (Sec. 4.3) for the assisted motion."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.ik import IkResult, WdlsSolver
from backend.kinematics import ArmKinematics
from backend.planning import CartesianQuintic
from backend.vision import PoseEstimate, goal_pose, offset_length

from ..config import AssistConfig, PlannerConfig
from ..errors import Unreachable
from .check import CheckResult, check_path

RETIME_ATTEMPTS = 6
RETIME_MARGIN = 1.5  # slack for the closed-loop IK, which lags near full joint speed


@dataclass(frozen=True)
class Target:
    """An object's estimated pose and the goal the TCP goes to in front of it."""

    estimate: PoseEstimate
    holding_tool: bool
    offset_m: float
    goal: np.ndarray
    """4x4 TCP goal pose in the base frame (eq. 6)."""


@dataclass(frozen=True)
class Plan:
    target: Target
    path: CartesianQuintic
    q_start: np.ndarray
    goal_solution: IkResult
    check: CheckResult

    @property
    def duration_s(self) -> float:
        return self.path.duration


def make_target(estimate: PoseEstimate, holding_tool: bool, config: AssistConfig) -> Target:
    offset = offset_length(
        config.approach_offset_mm / 1000, config.tool_length_mm / 1000, holding_tool
    )
    return Target(estimate, holding_tool, offset, goal_pose(estimate, offset))


def make_plan(
    target: Target,
    q_start: np.ndarray,
    kinematics: ArmKinematics,
    solver: WdlsSolver,
    soft_lower: np.ndarray,
    soft_upper: np.ndarray,
    config: PlannerConfig,
    limit_margin_rad: float = 0.0,
) -> Plan:
    """A quintic path from the present TCP pose to the target's goal, checked end to end;
    raises `Unreachable` with the reason when the goal or the path is refused."""
    solution = solver.solve(target.goal, q_start, limit_margin_rad=limit_margin_rad)
    if not solution.success:
        raise Unreachable(f"goal unreachable: {solution.reason}")
    outside = (solution.q < soft_lower) | (solution.q > soft_upper)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise Unreachable(
            f"goal unreachable: joint {i + 1} ({kinematics.names[i]}) would be at "
            f"{math.degrees(solution.q[i]):.1f} deg, outside its soft limits "
            f"[{math.degrees(soft_lower[i]):.1f}, {math.degrees(soft_upper[i]):.1f}] deg"
        )
    # v-bar is a limit, not a target: a path that would need more than a joint's speed
    # somewhere is stretched until it does not (a short fine move near the elbow, say).
    min_duration = config.min_duration_s
    for _ in range(RETIME_ATTEMPTS):
        path = CartesianQuintic.plan(
            kinematics.fk(q_start),
            target.goal,
            config.average_speed_m_s,
            math.radians(config.average_rate_deg_s),
            min_duration,
        )
        check = check_path(path, q_start, solver, kinematics, soft_lower, soft_upper, config)
        if check.ok or check.speed_ratio is None:
            break
        min_duration = path.duration * check.speed_ratio * RETIME_MARGIN
    if not check.ok:
        raise Unreachable(f"path refused: {check.reason}")
    return Plan(target, path, np.array(q_start, dtype=float), solution, check)
