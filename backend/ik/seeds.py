"""Deterministic restart postures for the position-level IK.

Newton's method from a far seed can walk the TCP along a straight line through places
the arm cannot reach (close to the shoulder, say), fold a joint onto its limit there and
stall. A coarse grid of postures, with their TCP poses computed once, gives starts that
are already near the goal in both position and orientation.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from backend.kinematics import ArmKinematics

# Grid points per joint: 3^6 = 729 postures, ~10 ms to build once, ~30 us to search.
LEVELS = 3


class SeedTable:
    """Postures on a grid inside the joint limits, searchable by TCP pose."""

    def __init__(self, kin: ArmKinematics, levels: int = LEVELS) -> None:
        axes = []
        for lo, hi, continuous in zip(kin.lower, kin.upper, kin.continuous, strict=True):
            if continuous:
                # Evenly around the circle; the roll's other values are 2 pi away.
                axes.append(
                    [2.0 * math.pi * (k / levels - 0.5 + 0.5 / levels) for k in range(levels)]
                )
            else:
                # Cell centres: a step inside each limit, where W_PL is still moderate.
                axes.append([lo + (hi - lo) * (k + 0.5) / levels for k in range(levels)])
        self.q = np.array(list(itertools.product(*axes)), dtype=float)
        poses = np.array([kin.fk(q) for q in self.q])
        self._p = poses[:, :3, 3]
        self._R = poses[:, :3, :3]

    def nearest(self, T_goal: np.ndarray, count: int, length_scale_m: float = 1.0) -> np.ndarray:
        """The `count` postures whose TCP is closest to T_goal (4x4), nearest first.

        Distance = |p - p_goal| / length_scale_m + rotation angle (rad) between the frames.
        """
        T_goal = np.asarray(T_goal, dtype=float)
        position = np.linalg.norm(self._p - T_goal[:3, 3], axis=1) / length_scale_m
        # trace(R_goal^T R) = sum of the elementwise product.
        trace = np.einsum("ij,kij->k", T_goal[:3, :3], self._R)
        angle = np.arccos(np.clip(0.5 * (trace - 1.0), -1.0, 1.0))
        order = np.argsort(position + angle, kind="stable")
        return self.q[order[:count]]
