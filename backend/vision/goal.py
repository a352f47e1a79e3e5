"""The goal of an assisted approach (paper Sec. 4.3, eqs. 5-6)."""

from __future__ import annotations

import math

import numpy as np

from .taps import PoseEstimate


def offset_length(t_o_m: float, tool_length_m: float, holding_tool: bool) -> float:
    """Eq. 5: the offset T_L = T_O without a tool, T_O + T_tool holding one, m."""
    for label, value in (("t_o_m", t_o_m), ("tool_length_m", tool_length_m)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{label} must be a finite length >= 0 m, got {value!r}")
    return t_o_m + tool_length_m if holding_tool else t_o_m


def goal_pose(estimate: PoseEstimate, offset_m: float) -> np.ndarray:
    """Eq. 6: the TCP goal, 4x4 base <- TCP, backed off ``offset_m`` along the approach axis.

    ``T_goal = T* + R [-T_L, 0, 0]^T`` with orientation R, so the TCP x (approach, out of
    the jaw) is aligned with the object's approach axis.
    """
    if not (math.isfinite(offset_m) and offset_m >= 0.0):
        raise ValueError(f"offset_m must be a finite length >= 0 m, got {offset_m!r}")
    goal = estimate.pose
    goal[:3, 3] = estimate.position + estimate.rotation @ np.array([-offset_m, 0.0, 0.0])
    return goal
