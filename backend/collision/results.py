"""What the collision model answers: a pair's distance, a path's verdict."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PairDistance:
    """The distance between two solids and where it is, base frame, m.

    `distance_m` is coal's signed distance: the gap when apart; when they touch or
    overlap, zero or the negative of the penetration depth. `body` is the arm's solid
    (of two arm solids, the one further out along the chain); `other` an obstacle or the
    other arm solid. `body_point`, `other_point`: the nearest points on each (when they
    overlap: the points coal's penetration depth runs between).
    """

    distance_m: float
    body: str
    other: str
    body_point: np.ndarray
    other_point: np.ndarray


@dataclass(frozen=True)
class PathVerdict:
    """`ok`, or the first place the path comes too close: the two solids, their clearance
    there (mm), when (s, on the path's own clock) and how far along (0..1 of its time).

    A refusal can show a clearance slightly above the asked minimum: the check refuses
    a posture whose clearance is within its resolution of the minimum, as it cannot
    prove the path stays clear beyond it (`CollisionModel.check_path`).
    """

    ok: bool
    body: str | None = None
    other: str | None = None
    clearance_mm: float | None = None
    time_s: float | None = None
    fraction: float | None = None
    postures: int = 0
    """How many postures the check measured (the start, the end and the steps between)."""
