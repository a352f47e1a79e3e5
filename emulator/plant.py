"""The arm's hydraulics: six joint velocity loops with hard stops, and the resolvers.

Per joint: the valve command passes a deadband, a first-order lag (the spool and flow
dynamics) follows it under velocity and acceleration saturation, and the position
integrates against hard stops at the URDF limits. A stop (watchdog, disable, hold,
e-stop) overrides the lag with a monitored deceleration ramp, as a controller's safe
stop does: each joint's speed may only fall, at its max speed / ramp time, so every
joint is at exactly zero within the ramp time (sooner when it was slower). Arrays are
joint 1 .. 6, SI units.
"""

from __future__ import annotations

import math

import numpy as np

from protocol.urdf import Robot

from .config import EmulatorConfig

REST_EPS_RAD_S = 1e-12
"""A ramp's speed cap below this is zero (rounding would leave a joint creeping)."""


class Plant:
    def __init__(self, robot: Robot, config: EmulatorConfig, rng: np.random.Generator) -> None:
        joints = robot.arm_joints
        self.names = [j.name for j in joints]
        self.lower = np.array([j.lower for j in joints])
        self.upper = np.array([j.upper for j in joints])
        self.v_max = np.array([j.velocity for j in joints])
        self.continuous = np.array([j.continuous for j in joints])
        self.tau = np.array(config.hydraulics.tau_s)
        self.a_max = np.array(config.hydraulics.accel_limit_rad_s2)
        self.deadband = config.hydraulics.deadband * self.v_max
        self.flag_margin = config.limit_flag_margin_rad
        self.lsb = 2 * math.pi / (1 << config.resolver.bits)
        self.noise = config.resolver.noise_rad
        self.rng = rng

        q0 = np.radians(config.initial_positions_deg)
        outside = ~self.continuous & ((q0 < self.lower) | (q0 > self.upper))
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise ValueError(
                f"emulator.initial_positions_deg: joint {i + 1} ({self.names[i]}) at "
                f"{config.initial_positions_deg[i]} deg is outside its limits "
                f"[{math.degrees(self.lower[i]):.1f}, {math.degrees(self.upper[i]):.1f}] deg"
            )
        self.q = q0.astype(float)
        self.v = np.zeros(6)
        self.demand = np.zeros(6)
        self.stuck = np.zeros(6, dtype=bool)
        self._ramp: tuple[float, np.ndarray, np.ndarray] | None = None  # start, |v0|, decel

    # -- commands -------------------------------------------------------------------
    def command(self, velocities: np.ndarray) -> None:
        """A new valve demand; leaves any stop ramp (only the controller calls this)."""
        self.demand = np.clip(velocities, -self.v_max, self.v_max)
        self._ramp = None

    def stop(self, now: float, ramp_s: float) -> None:
        """Ramp every joint to zero, from full speed within ``ramp_s``; a steeper ramp
        overrides a gentler one, never the other way round."""
        self.demand = np.zeros(6)
        decel = self.v_max / max(ramp_s, 1e-9)
        if self._ramp is not None and np.all(decel <= self._ramp[2]):
            return
        self._ramp = (now, np.abs(self.v), decel)

    @property
    def stopping(self) -> bool:
        return self._ramp is not None

    # -- dynamics -------------------------------------------------------------------
    def step(self, now: float, dt: float) -> None:
        """Advance ``dt`` seconds to ``now``. The lag is integrated in closed form
        (saturated: constant acceleration; else exponential), so a step of any length
        gives the same trajectory: a command applied part-way between two 1 ms ticks
        acts from that instant, not from a tick."""
        if not (self.demand.any() or self.v.any()):
            return  # at rest and told nothing: nothing can change
        magnitude = np.maximum(np.abs(self.demand) - self.deadband, 0.0)
        target = np.sign(self.demand) * magnitude * self.v_max / (self.v_max - self.deadband)
        v, q = _lag(self.v, self.q, target, self.tau, self.a_max, dt)
        v = np.clip(v, -self.v_max, self.v_max)
        if self._ramp is not None:
            start, v0, decel = self._ramp
            cap = np.maximum(v0 - decel * max(now - start, 0.0), 0.0)
            cap[cap < REST_EPS_RAD_S] = 0.0  # the ramp ends at exactly zero
            capped = np.abs(v) > cap
            v = np.clip(v, -cap, cap)
            # Under the cap the speed falls linearly: the trapezoid is exact for it.
            q = np.where(capped, self.q + 0.5 * (self.v + v) * dt, q)
        v[self.stuck] = 0.0
        q = np.where(self.stuck, self.q, q)
        # Hard stops: the joint lands on the stop and loses its velocity into it.
        below = ~self.continuous & (q <= self.lower)
        above = ~self.continuous & (q >= self.upper)
        q = np.where(below, self.lower, np.where(above, self.upper, q))
        v = np.where((below & (v < 0)) | (above & (v > 0)), 0.0, v)
        self.q, self.v = q, v

    def rest_time(self) -> float | None:
        """When a stop ramp under way has every joint at exactly zero (the ramp's end
        for the fastest joint), or None when no stop is under way."""
        if self._ramp is None:
            return None
        start, v0, decel = self._ramp
        return start + float(np.max(v0 / decel))

    # -- sensing --------------------------------------------------------------------
    @property
    def at_rest(self) -> bool:
        return not self.v.any()

    @property
    def at_min(self) -> np.ndarray:
        return ~self.continuous & (self.q <= self.lower + self.flag_margin)

    @property
    def at_max(self) -> np.ndarray:
        return ~self.continuous & (self.q >= self.upper - self.flag_margin)

    def measured_positions(self) -> np.ndarray:
        """Resolver readings: noisy, quantised, clipped to the stops, roll wrapped to [-pi, pi)."""
        q = self.q + self.rng.normal(0.0, self.noise, 6) if self.noise else self.q.copy()
        q = np.round(q / self.lsb) * self.lsb
        q = np.where(self.continuous, (q + math.pi) % (2 * math.pi) - math.pi, q)
        return np.where(self.continuous, q, np.clip(q, self.lower, self.upper))

    def measured_velocities(self) -> np.ndarray:
        return self.v.copy()


def _lag(
    v: np.ndarray,
    q: np.ndarray,
    target: np.ndarray,
    tau: np.ndarray,
    a_max: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact solution over ``dt`` of dv/dt = clip((target - v) / tau, +-a_max), dq/dt = v:
    constant acceleration while the error exceeds a_max * tau, exponential after."""
    error = target - v
    direction = np.sign(error)
    t_sat = np.clip((np.abs(error) - a_max * tau) / a_max, 0.0, dt)
    v1 = v + direction * a_max * t_sat
    q1 = q + v * t_sat + 0.5 * direction * a_max * t_sat**2
    t_exp = dt - t_sat
    decay = np.exp(-t_exp / tau)
    error1 = target - v1
    return target - error1 * decay, q1 + target * t_exp - error1 * tau * (1.0 - decay)
