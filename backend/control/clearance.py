"""Tele-operation slows and stops near obstacles, as MoveIt Servo's collision check does.

Every cycle of tele-operation, the nearest pair of bodies (arm vs site, arm vs itself) is
measured where the arm is and where the commanded velocity takes it ``lookahead_s``
later. Moving away from the nearest obstacle, or along it, is always allowed: the
operator can back out of any corner. Moving toward it scales the whole command (its
direction kept) linearly from 1 at ``slowdown`` to 0 at ``stop``, judged at the looked-
ahead distance, so that a faster approach is slowed sooner. The assisted path needs no
guard: the pre-motion check has already kept the whole of it clear (docs/collision.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Nearest(Protocol):
    """The nearest pair at a posture: its distance (m, <= 0 in contact) and its bodies."""

    distance_m: float
    body_a: str
    body_b: str


@dataclass
class ClearanceGuard:
    nearest: Callable[[np.ndarray], Nearest]
    """The nearest pair at joint angles q (rad)."""
    slowdown_m: float
    stop_m: float
    lookahead_s: float
    last: Nearest | None = None
    """The nearest pair where the arm was at the last guarded cycle (for the state)."""
    scale: float = 1.0
    """The last scale applied to the command (1 = not slowed)."""

    def limit(self, q: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """``velocities`` (rad/s) slowed for the clearance ahead of ``q`` (rad)."""
        here = self.last = self.nearest(q)
        if not velocities.any():
            self.scale = 1.0
            return velocities
        ahead = self.nearest(q + velocities * self.lookahead_s)
        if ahead.distance_m >= here.distance_m:
            self.scale = 1.0
        else:
            span = self.slowdown_m - self.stop_m
            self.scale = float(np.clip((ahead.distance_m - self.stop_m) / span, 0.0, 1.0))
        return velocities * self.scale
