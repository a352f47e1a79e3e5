"""The arm's hydraulics: one velocity loop per joint with hard stops, and the resolvers.

Per joint: the valve command passes a deadband, a first-order lag (the spool and flow
dynamics) follows it under velocity and acceleration saturation, and the position
integrates against hard stops at the URDF limits and against the stops the world's
contacts set (`set_contact_stops`: a joint whose motion would press a link further into a
solid stops there, as on a hard stop, and stays free to move back out). A stop (watchdog,
disable, hold, e-stop) overrides the lag with a monitored deceleration ramp, as a
controller's safe stop does: each joint's speed may only fall, at its max speed / ramp
time, so every joint is at exactly zero within the ramp time (sooner when it was slower).
Arrays are joint 1 .. N_JOINTS, SI units.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from protocol.messages import N_JOINTS
from protocol.urdf import Robot

from .config import EmulatorConfig

REST_EPS_RAD_S = 1e-12
"""A ramp's speed cap below this is zero (rounding would leave a joint creeping)."""


class _Joint(NamedTuple):
    tau: float
    a_max: float
    v_max: float
    deadband: float
    lower: float
    upper: float
    """The hard stops, rad (infinite for a continuous joint)."""
    continuous: bool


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
        self.v = np.zeros(N_JOINTS)
        self.stuck = np.zeros(N_JOINTS, dtype=bool)
        self._ramp: tuple[float, list[float], list[float]] | None = None  # start, |v0|, decel
        # Per joint, as Python floats: six joints are too few for NumPy's per-call cost
        # to pay off, and `step` runs a few hundred times a second.
        self._joints = [
            _Joint(*values)
            for values in zip(
                self.tau.tolist(),
                self.a_max.tolist(),
                self.v_max.tolist(),
                self.deadband.tolist(),
                self.lower.tolist(),
                self.upper.tolist(),
                self.continuous.tolist(),
                strict=True,
            )
        ]
        self._target = [0.0] * N_JOINTS
        """The lag's target speed per joint: the demand through the deadband."""
        self.contact_lower = [-math.inf] * N_JOINTS
        self.contact_upper = [math.inf] * N_JOINTS
        """The contacts' stops per joint, rad (infinite where no contact blocks it)."""
        self._stops = list(zip(self.lower.tolist(), self.upper.tolist(), strict=True))
        """Per joint, the nearer of the hard stop and the contact stop on either side."""

    # -- commands -------------------------------------------------------------------
    def command(self, velocities: np.ndarray) -> None:
        """A new valve demand; leaves any stop ramp (only the controller calls this)."""
        self._target = [
            _valve_target(demand, joint.v_max, joint.deadband)
            for demand, joint in zip(
                np.asarray(velocities, dtype=float).tolist(), self._joints, strict=True
            )
        ]
        self._ramp = None

    def stop(self, now: float, ramp_s: float) -> None:
        """Ramp every joint to zero, from full speed within ``ramp_s``; a steeper ramp
        overrides a gentler one, never the other way round."""
        self._target = [0.0] * N_JOINTS
        decel = (self.v_max / max(ramp_s, 1e-9)).tolist()
        if self._ramp is not None and all(
            d <= r for d, r in zip(decel, self._ramp[2], strict=True)
        ):
            return
        self._ramp = (now, np.abs(self.v).tolist(), decel)

    def set_contact_stops(self, lower: list[float], upper: list[float]) -> None:
        """The angles (rad) the world's contacts let each joint reach (infinite: free).
        A joint already on a new stop loses its speed into it at once, as on a hard stop."""
        if lower == self.contact_lower and upper == self.contact_upper:
            return  # the same as the last step's: mostly none at all
        self.contact_lower, self.contact_upper = list(lower), list(upper)
        self._stops = [
            (max(hard_lo, lo), min(hard_hi, hi))
            for hard_lo, hard_hi, lo, hi in zip(
                self.lower.tolist(), self.upper.tolist(), lower, upper, strict=True
            )
        ]
        v = self.v.tolist()
        for i, (q, (lo, hi)) in enumerate(zip(self.q.tolist(), self._stops, strict=True)):
            if q <= lo:
                v[i] = max(v[i], 0.0)
            if q >= hi:  # not elif: two contacts may block both ways at one angle
                v[i] = min(v[i], 0.0)
        self.v = np.array(v)

    @property
    def stopping(self) -> bool:
        return self._ramp is not None

    # -- dynamics -------------------------------------------------------------------
    def step(self, now: float, dt: float) -> None:
        """Advance ``dt`` seconds to ``now``. The lag is integrated in closed form
        (saturated: constant acceleration; else exponential), so a step of any length
        gives the same trajectory: a command applied part-way between two 1 ms ticks
        acts from that instant, not from a tick."""
        v_before, q_before = self.v.tolist(), self.q.tolist()
        if not (any(self._target) or any(v_before)):
            return  # at rest and told nothing: nothing can change
        caps = self._ramp_caps(now)
        stuck = self.stuck.tolist()
        v_after, q_after = [], []
        for i, (tau, a_max, v_max, _, _, _, _) in enumerate(self._joints):
            lower, upper = self._stops[i]
            v0, q0 = v_before[i], q_before[i]
            v, q = _lag(v0, q0, self._target[i], tau, a_max, dt)
            v = min(max(v, -v_max), v_max)
            if caps is not None and abs(v) > caps[i]:
                v = min(max(v, -caps[i]), caps[i])
                # Under the cap the speed falls linearly: the trapezoid is exact for it.
                q = q0 + 0.5 * (v0 + v) * dt
            if stuck[i]:
                v, q = 0.0, q0
            # Hard stops and contact stops: the joint lands on the stop and loses its
            # velocity into it (a continuous joint's limits are infinite).
            if q <= lower:
                q, v = lower, max(v, 0.0)
            if q >= upper:  # not elif: two contacts may block both ways at one angle
                q, v = upper, min(v, 0.0)
            v_after.append(v)
            q_after.append(q)
        self.q, self.v = np.array(q_after), np.array(v_after)

    def _ramp_caps(self, now: float) -> list[float] | None:
        """Each joint's speed limit under the stop ramp at ``now``, None without a stop."""
        if self._ramp is None:
            return None
        start, v0, decel = self._ramp
        elapsed = max(now - start, 0.0)
        caps = [max(v - d * elapsed, 0.0) for v, d in zip(v0, decel, strict=True)]
        return [0.0 if cap < REST_EPS_RAD_S else cap for cap in caps]  # ends at exactly zero

    def rest_time(self) -> float | None:
        """When a stop ramp under way has every joint at exactly zero (the ramp's end
        for the fastest joint), or None when no stop is under way."""
        if self._ramp is None:
            return None
        start, v0, decel = self._ramp
        return start + max(v / d for v, d in zip(v0, decel, strict=True))

    # -- sensing --------------------------------------------------------------------
    @property
    def at_rest(self) -> bool:
        return not self.v.any()

    @property
    def at_min(self) -> np.ndarray:
        """On (or within the flag margin of) the lower hard stop or a contact's stop."""
        hard = ~self.continuous & (self.q <= self.lower + self.flag_margin)
        return hard | (self.q <= np.array(self.contact_lower) + self.flag_margin)

    @property
    def at_max(self) -> np.ndarray:
        hard = ~self.continuous & (self.q >= self.upper - self.flag_margin)
        return hard | (self.q >= np.array(self.contact_upper) - self.flag_margin)

    def measured_positions(self) -> np.ndarray:
        """Resolver readings: noisy, quantised, clipped to the stops, roll wrapped to [-pi, pi)."""
        q = self.q + self.rng.normal(0.0, self.noise, N_JOINTS) if self.noise else self.q
        readings = []
        for value, joint in zip(
            (np.round(q / self.lsb) * self.lsb).tolist(), self._joints, strict=True
        ):
            if joint.continuous:
                readings.append((value + math.pi) % (2 * math.pi) - math.pi)
            else:
                readings.append(min(max(value, joint.lower), joint.upper))
        return np.array(readings)

    def measured_velocities(self) -> np.ndarray:
        return self.v.copy()


def _valve_target(demand: float, v_max: float, deadband: float) -> float:
    """The speed a valve demand gives: clipped to the joint's speed, nothing inside the
    deadband, the rest rescaled so a full demand is full speed."""
    magnitude = max(abs(min(max(demand, -v_max), v_max)) - deadband, 0.0)
    return math.copysign(magnitude * v_max / (v_max - deadband), demand) if magnitude else 0.0


def _lag(
    v: float, q: float, target: float, tau: float, a_max: float, dt: float
) -> tuple[float, float]:
    """Exact solution over ``dt`` of dv/dt = clip((target - v) / tau, +-a_max), dq/dt = v:
    constant acceleration while the error exceeds a_max * tau, exponential after."""
    error = target - v
    t_sat = min(max((abs(error) - a_max * tau) / a_max, 0.0), dt)
    if t_sat > 0.0:
        accel = math.copysign(a_max, error)
        q = q + v * t_sat + 0.5 * accel * (t_sat * t_sat)
        v = v + accel * t_sat
    t_exp = dt - t_sat
    decay = math.exp(-t_exp / tau)
    error = target - v
    return target - error * decay, q + target * t_exp - error * tau * (1.0 - decay)
