"""Tele-operation slows and stops near obstacles, as MoveIt Servo's collision check does.

Every cycle of tele-operation, the pairs of solids near each other (arm vs site, arm vs
itself) are measured where the arm is and where the commanded velocity takes it
``lookahead_s`` later. A pair the motion takes apart, or keeps apart, never holds it
back: the operator can always back out of a corner. A pair it brings nearer scales the
whole command (its direction kept) linearly from 1 at the slowdown distance down toward
0 at the stop distance, judged at the looked-ahead distance, so that a faster approach
is slowed sooner; the nearest such pair decides. The scale keeps a floor, the creep,
until the looked-ahead distance reaches the stop, where it is 0: the approach ends, at
rest, instead of slowing ever more without end. Pairs of two arm solids have distances
of their own (some sit a few centimetres apart by design). The assisted path needs no
guard: the pre-motion check has kept the whole of it clear (docs/collision.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Pair(Protocol):
    """Two solids and their distance (m, <= 0 in contact)."""

    distance_m: float
    body: str
    other: str


@dataclass(frozen=True)
class Zone:
    """Where the law acts: from 1 at ``slowdown_m`` down to ``creep``, then 0 from
    ``stop_m`` in."""

    slowdown_m: float
    stop_m: float
    creep: float

    def scale(self, distance_m: float) -> float:
        if distance_m <= self.stop_m:
            return 0.0
        span = self.slowdown_m - self.stop_m
        return float(np.clip((distance_m - self.stop_m) / span, self.creep, 1.0))


@dataclass
class ClearanceGuard:
    pairs: Callable[[np.ndarray], Iterable[Pair]]
    """The pairs within the slowdown distances at joint angles q (rad)."""
    obstacles: frozenset[str]
    """The names of the solids that are not the arm's."""
    obstacle_zone: Zone
    self_zone: Zone
    lookahead_s: float
    nearest: Pair | None = None
    """The nearest pair where the arm was at the last guarded cycle (for the state)."""
    scale: float = 1.0
    """The last scale applied to the command (1 = not slowed)."""
    limited_by: Pair | None = None
    """The pair that set the last scale below 1, if any."""

    def report(self) -> dict | None:
        """The nearest pair and the slowing, as the API gives them (None before any)."""
        nearest = self.nearest
        if nearest is None:
            return None
        by = self.limited_by
        return {
            "bodies": [nearest.body, nearest.other],
            "distance_mm": round(nearest.distance_m * 1000, 1),
            "scale": round(self.scale, 3),
            "slowed_by": None if by is None else [by.body, by.other],
        }

    def limit(self, q: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """``velocities`` (rad/s) slowed for the clearance ahead of ``q`` (rad)."""
        here = {(p.body, p.other): p for p in self.pairs(q)}
        self.nearest = min(here.values(), key=lambda p: p.distance_m, default=None)
        self.scale, self.limited_by = 1.0, None
        if not velocities.any():
            return velocities
        for pair in self.pairs(q + velocities * self.lookahead_s):
            before = here.get((pair.body, pair.other))
            if before is not None and pair.distance_m >= before.distance_m:
                continue  # this motion does not bring these two nearer
            zone = self.obstacle_zone if pair.other in self.obstacles else self.self_zone
            scale = zone.scale(pair.distance_m)
            if scale < self.scale:
                self.scale, self.limited_by = scale, pair
        return velocities * self.scale
