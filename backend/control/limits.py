"""Limits enforced on every demand before it is written: soft joint limits, joint speed
(direction-preserving), and the change of the commanded speed per cycle."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controllers import Demand


@dataclass
class JointLimits:
    soft_lower: np.ndarray
    soft_upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    deadband: np.ndarray
    """Valve deadband to compensate per joint, rad/s (0 = none)."""
    soft_limit_gain: float = 1.0
    """Near a soft limit the speed toward it may be at most gain x the distance left:
    an exponential approach that the hydraulic lag cannot carry past the limit."""

    def enforce(self, demand: Demand, q: np.ndarray, previous: np.ndarray, period: float) -> Demand:
        v = demand.velocities.astype(float).copy()
        # Soft limits: ease in, never drive further out (and never pull back by itself).
        g = self.soft_limit_gain
        v = np.minimum(v, np.maximum(g * (self.soft_upper - q), 0.0))
        v = np.maximum(v, np.minimum(g * (self.soft_lower - q), 0.0))
        scale = np.max(np.abs(v) / self.velocity)
        if scale > 1.0:
            v /= scale
        step = self.acceleration * period
        v = np.clip(v, previous - step, previous + step)
        return Demand(v, demand.jaw, demand.tool)

    def compensate_deadband(self, v: np.ndarray) -> np.ndarray:
        """Add the valve deadband in the direction of motion, smoothly through zero, so
        small P-loop corrections are not swallowed by the valve."""
        # The blend is a tenth of the deadband wide: far above the P loop's response to
        # resolver noise (~1e-5 rad/s), narrow enough to leave < 0.5 mm steady-state error.
        width = np.maximum(0.1 * self.deadband, 1e-9)
        out = v + self.deadband * np.tanh(v / width)
        return np.clip(out, -self.velocity, self.velocity)
