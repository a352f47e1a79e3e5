"""Letting the arm near the object it is going for.

The jaw must reach the handle it will seize, so the handle cannot count against the
clearance there; it must still count everywhere else (the jaw's back against the
handle's far end, the forearm against the tool's body). The rule is deliberately plain:
a pair with an exempt obstacle is ignored while its nearest point on the obstacle lies
within `radius_m` of `point` (the planned grasp), and counts like any other when it does
not. Only that nearest point is looked at: a solid near the grasp and, at the same time,
almost as near to another part of the obstacle outside the ball is not seen there.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Exemption:
    """Obstacles (by name) exempt from the clearance near one point (base frame, m), for
    every arm solid or only for ``bodies``."""

    obstacles: frozenset[str]
    point: tuple[float, float, float]
    radius_m: float
    bodies: frozenset[str] | None = None
    may_overlap: bool = False
    """Whether the solids may pass into each other there (the jaw closing on the handle
    it seizes); else the exemption relaxes the margin only (`model.EXEMPT_OVERLAP_M`)."""

    @classmethod
    def near(
        cls,
        obstacles: Iterable[str] | str,
        point,
        radius_m: float,
        bodies: Iterable[str] | None = None,
        may_overlap: bool = False,
    ) -> Exemption:
        names = frozenset([obstacles] if isinstance(obstacles, str) else obstacles)
        centre = tuple(float(v) for v in np.asarray(point, dtype=float).reshape(3))
        if not (math.isfinite(radius_m) and radius_m >= 0.0) or not all(
            math.isfinite(v) for v in centre
        ):
            raise ValueError(
                f"an exemption needs a finite point and radius >= 0 m, got {radius_m!r}"
            )
        chosen = None if bodies is None else frozenset(bodies)
        return cls(names, centre, float(radius_m), chosen, may_overlap)

    def ignores(
        self,
        obstacle: str,
        obstacle_point: np.ndarray,
        body: str | None = None,
        overlapping: bool = False,
    ) -> bool:
        """Whether a pair whose nearest point on `obstacle` is `obstacle_point` is ignored
        (``body``: the arm solid of the pair; ``overlapping``: its solids overlap)."""
        if obstacle not in self.obstacles or (overlapping and not self.may_overlap):
            return False
        if self.bodies is not None and body not in self.bodies:
            return False
        p = obstacle_point
        dx, dy, dz = p[0] - self.point[0], p[1] - self.point[1], p[2] - self.point[2]
        return dx * dx + dy * dy + dz * dz <= self.radius_m * self.radius_m


@dataclass(frozen=True)
class Exemptions:
    """Several exemptions at once: a pair is ignored when any of them ignores it."""

    zones: tuple[Exemption, ...]

    def ignores(
        self,
        obstacle: str,
        obstacle_point: np.ndarray,
        body: str | None = None,
        overlapping: bool = False,
    ) -> bool:
        return any(z.ignores(obstacle, obstacle_point, body, overlapping) for z in self.zones)
