"""Rest-to-rest Cartesian motion with a quintic time scaling (paper Sec. 4.3, the planner).

Position moves on the straight line from start to goal, orientation on the geodesic
(SLERP) ``R(t) = R0 exp(s(t) log(R0^T R1))``, both with the same scaling s(t), so the TCP
starts and stops with zero velocity and acceleration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

ROTATION_TOLERANCE = 1e-6  # |R^T R - I| accepted in a start or goal pose
QUINTIC_PEAK_SPEED_RATIO = 1.875  # max ds/dtau of 10 tau^3 - 15 tau^4 + 6 tau^5 (at 0.5)

Scalar = float | np.ndarray


def quintic_scaling(tau: Scalar) -> tuple[Scalar, Scalar, Scalar]:
    """s = 10 tau^3 - 15 tau^4 + 6 tau^5 and its first two derivatives in tau.

    ``tau`` (normalised time, t / duration) is clamped to [0, 1]: before the start and
    after the end, s stays at 0 or 1 and its derivatives are zero.
    """
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2
    d2s = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, d2s


@dataclass(frozen=True)
class PathSample:
    """One point of the path at time ``t`` s from its start, base frame.

    ``pose`` 4x4 base <- TCP; ``twist`` (6,) [v (m/s); omega (rad/s)]; ``acceleration`` (6,)
    [dv/dt (m/s^2); domega/dt (rad/s^2)].
    """

    t: float
    pose: np.ndarray
    twist: np.ndarray
    acceleration: np.ndarray


def _checked_pose(name: str, pose: np.ndarray) -> np.ndarray:
    pose = np.array(pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(
            f"{name} must be a finite 4x4 homogeneous transform, got shape {pose.shape}"
        )
    rotation = pose[:3, :3]
    error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if error > ROTATION_TOLERANCE or np.linalg.det(rotation) < 0.0:
        raise ValueError(
            f"{name}'s rotation must be orthonormal with det +1 (to {ROTATION_TOLERANCE}), "
            f"off by {error:.3g}"
        )
    return pose


class CartesianQuintic:
    """A straight-line, SLERP-oriented, quintic-timed path between two TCP poses."""

    def __init__(self, start: np.ndarray, goal: np.ndarray, duration_s: float) -> None:
        self._start = _checked_pose("start", start)
        self._goal = _checked_pose("goal", goal)
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s must be a finite time > 0 s, got {duration_s!r}")
        self._duration = float(duration_s)
        self._start.setflags(write=False)
        self._goal.setflags(write=False)
        self._delta_p = self._goal[:3, 3] - self._start[:3, 3]
        r0 = self._start[:3, :3]
        # Rotation vector of R0^T R1 (start frame); R0 of it is the fixed axis in the base.
        self._rotvec = Rotation.from_matrix(r0.T @ self._goal[:3, :3]).as_rotvec()
        self._axis_base = r0 @ self._rotvec

    @classmethod
    def plan(
        cls,
        T_start: np.ndarray,  # the paper's pose notation
        T_goal: np.ndarray,
        v_avg_m_s: float,
        w_avg_rad_s: float,
        min_duration_s: float = 0.5,
    ) -> CartesianQuintic:
        """The path from T_start to T_goal (4x4 base <- TCP) at the given average speeds.

        Duration ``max(max_k |x_goal,k - x_start,k| / v_avg, angle / w_avg, min_duration_s)``:
        the first term is the paper's (component-wise maximum over x, y, z); the rotational
        bound keeps a pure rotation from being instantaneous; the minimum keeps tiny moves
        gentle. The peak speed of a rest-to-rest quintic is 1.875 x its average (at the
        midpoint), so the TCP peaks at 1.875 v_avg on the dominant axis (or 1.875 w_avg).
        """
        for name, value in (("v_avg_m_s", v_avg_m_s), ("w_avg_rad_s", w_avg_rad_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite speed > 0, got {value!r}")
        if not (math.isfinite(min_duration_s) and min_duration_s > 0.0):
            raise ValueError(f"min_duration_s must be a finite time > 0 s, got {min_duration_s!r}")
        start, goal = _checked_pose("T_start", T_start), _checked_pose("T_goal", T_goal)
        linear = float(np.abs(goal[:3, 3] - start[:3, 3]).max()) / v_avg_m_s
        angle = float(Rotation.from_matrix(start[:3, :3].T @ goal[:3, :3]).magnitude())
        return cls(start, goal, max(linear, angle / w_avg_rad_s, min_duration_s))

    @property
    def duration(self) -> float:
        """The path's duration, s."""
        return self._duration

    @property
    def start(self) -> np.ndarray:
        """The start pose, 4x4 (read-only)."""
        return self._start

    @property
    def goal(self) -> np.ndarray:
        """The goal pose, 4x4 (read-only)."""
        return self._goal

    def sample(self, t: float) -> PathSample:
        """Pose, twist and acceleration at ``t`` s, clamped to [0, duration]."""
        t = min(max(float(t), 0.0), self._duration)
        s, ds, d2s = (float(x) for x in quintic_scaling(t / self._duration))
        rate, rate2 = ds / self._duration, d2s / self._duration**2
        pose = np.eye(4)
        pose[:3, :3] = self._start[:3, :3] @ Rotation.from_rotvec(s * self._rotvec).as_matrix()
        pose[:3, 3] = self._start[:3, 3] + s * self._delta_p
        twist = np.concatenate([rate * self._delta_p, rate * self._axis_base])
        acceleration = np.concatenate([rate2 * self._delta_p, rate2 * self._axis_base])
        return PathSample(t, pose, twist, acceleration)

    def samples(self, dt: float) -> list[PathSample]:
        """Samples every ``dt`` s from 0, the last one exactly at the duration."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a finite time > 0 s, got {dt!r}")
        count = math.ceil(self._duration / dt - 1e-9)
        return [self.sample(k * dt) for k in range(count)] + [self.sample(self._duration)]
