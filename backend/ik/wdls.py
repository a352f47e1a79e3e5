"""Weighted damped least-squares inverse kinematics (paper eqs. 7-10).

`WdlsSolver.step` is one closed-loop IK (CLIK) cycle at the velocity level: the task
velocity `xdot = twist_desired + K e` is mapped to joint velocities with

    J_W = J W^(-1/2),   theta_dot_W = J_W+ xdot + (I - J_W+ J_W) qdot0_W,
    J_W+ = J_W^T (J_W J_W^T + lambda^2 I)^(-1),   theta_dot = W^(-1/2) theta_dot_W,

with `W = W_PL W_VL` (weights.py), then scaled, direction preserved, under the joint
velocity limits. `WdlsSolver.solve` reuses the same pieces for a position-level solve
(ik/position.py). Units: m, rad, s; twists are [v (m/s); omega (rad/s)] in the base frame.

Note for this arm: six joints on a six-dimensional task with lambda = 0 give
J_W+ = W^(1/2) J^(-1), so theta_dot = J^(-1) xdot whatever W is; the weights shape the
solution only while damped, near singularities.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from backend.kinematics import ArmKinematics

from . import weights as wt
from .position import IkResult, solve_position
from .seeds import SeedTable
from .task import pose_error

__all__ = ["IkResult", "StepResult", "WdlsConfig", "WdlsSolver"]


@dataclass(frozen=True)
class WdlsConfig:
    """Gains and thresholds of the WDLS solver. SI units, radians."""

    epsilon: float = 0.04
    """sigma_min (unit-scaled Jacobian) below which damping fades in (paper eq. 8)."""
    lambda_max: float = 0.08
    """Damping at a singularity (same units as sigma)."""
    length_scale_m: float = 1.0
    """Characteristic length dividing the linear rows, making J's rows commensurate."""
    position_gain: float = 2.0
    """CLIK position error gain, 1/s."""
    orientation_gain: float = 2.0
    """CLIK orientation error gain, 1/s."""
    use_joint_limit_weight: bool = True
    use_velocity_weight: bool = True
    max_step_position_m: float = 1.0
    """solve(): the position error one Newton iteration aims to remove at most, m."""
    max_step_rotation_rad: float = 2.0
    """solve(): the rotation error one Newton iteration aims to remove at most, rad."""
    max_step_joint_rad: float = 1.0
    """solve(): the largest joint change of one Newton iteration, rad."""
    solve_damping_error: float = 0.05
    """solve(): below this error (|e_p| / length_scale_m + |e_r|) lambda fades in
    proportion, so the last iterations next to a singular goal are Newton's and converge
    fast instead of creeping (damped steps only remove sigma^2 / (sigma^2 + lambda^2))."""
    solve_damping_floor: float = 1e-3
    """solve(): the least lambda. Undamped, a square J ignores W (J_W+ = W^(1/2) J^(-1)),
    so a joint clamped at its bound and pushing on would keep pushing; with this floor its
    capped W_PL freezes it and the other joints take over. Negligible elsewhere (1e-6 vs
    sigma^2)."""

    def __post_init__(self) -> None:
        for name in (
            "epsilon",
            "length_scale_m",
            "max_step_position_m",
            "max_step_rotation_rad",
            "max_step_joint_rad",
            "solve_damping_error",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"WdlsConfig.{name} must be finite and > 0, got {value}")
        for name in ("lambda_max", "position_gain", "orientation_gain", "solve_damping_floor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"WdlsConfig.{name} must be finite and >= 0, got {value}")


@dataclass(frozen=True)
class StepResult:
    """One CLIK cycle's output. `qdot` in rad/s, already within the velocity limits."""

    qdot: np.ndarray
    weights: np.ndarray
    """Diagonal of W = W_PL W_VL (dimensionless, >= 1)."""
    damping: float
    """lambda (unit-scaled Jacobian units)."""
    sigma_min: float
    scale: float
    """Factor applied to keep every |qdot_i| within its limit: 1.0 if none was needed,
    0.0 when a non-finite input stopped the step."""
    error: np.ndarray
    """[position (m); rotation vector (rad)] from the current pose to T_desired."""


class WdlsSolver:
    """WDLS inverse kinematics of one arm (paper eqs. 7-10); see the module docstring."""

    def __init__(self, kinematics: ArmKinematics, config: WdlsConfig | None = None) -> None:
        self.kinematics = kinematics
        self.config = config if config is not None else WdlsConfig()
        n = kinematics.n
        self._n = n
        self._vmax = kinematics.velocity_limits.tolist()
        self._weighting = wt.JointWeighting(
            kinematics.lower,
            kinematics.upper,
            kinematics.velocity_limits,
            use_joint_limit_weight=self.config.use_joint_limit_weight,
            use_velocity_weight=self.config.use_velocity_weight,
        )
        # Work buffers, reused: the cycle should not allocate what it can keep. They make
        # a solver non-reentrant: one per thread.
        self._JT = np.empty((n, 6))
        self._JT_flat = self._JT.reshape(-1)  # a view: a flat list fills it fastest
        self._JWT = np.empty((n, 6))
        self._gram = np.empty((6, 6))
        self._B = np.empty((6, 6))
        self._eye = np.eye(6)
        self._inv_length = 1.0 / self.config.length_scale_m
        self._seed_table: SeedTable | None = None

    @property
    def seed_table(self) -> SeedTable:
        """Restart postures for solve(), built on first use (~10 ms)."""
        if self._seed_table is None:
            self._seed_table = SeedTable(self.kinematics)
        return self._seed_table

    def weighted_dls(
        self,
        columns: Sequence[float],
        xdot: Sequence[float],
        weights: Sequence[float],
        qdot0: Sequence[float] | None = None,
        damping_scale: float = 1.0,
        damping_floor: float = 0.0,
    ) -> tuple[np.ndarray, float, float]:
        """Joint velocity for a task velocity: eqs. 7-10 with damping from sigma_min.

        `columns`: the 6 x n Jacobian ([v; omega]) column after column, as from
        `ArmKinematics.walk_floats`; `xdot`: task velocity (m/s, rad/s); `weights`: the
        diagonal of W; `qdot0`: an optional joint-space velocity (rad/s) whose weighted
        image W^(1/2) qdot0 is projected into the null space of J_W; `damping_scale`
        multiplies lambda (the position solve fades it out next to the goal) and
        `damping_floor` bounds it from below (so that W acts at all). J and xdot
        are unit-scaled first, so lambda and epsilon share one unit. Returns
        (theta_dot rad/s, lambda, sigma_min).
        """
        JT = self._JT  # J^T, n x 6: the columns arrive in this order
        self._JT_flat[:] = columns
        rhs = list(xdot)
        if self._inv_length != 1.0:
            JT[:, :3] *= self._inv_length
            rhs[0] *= self._inv_length
            rhs[1] *= self._inv_length
            rhs[2] *= self._inv_length
        cfg = self.config
        sigma = wt.smallest_singular_value_of_gram(np.dot(JT.T, JT, out=self._gram))
        lam = max(wt.damping(sigma, cfg.epsilon, cfg.lambda_max) * damping_scale, damping_floor)
        inv_sqrt_w = np.array([1.0 / math.sqrt(w) for w in weights])
        # J_W^T = W^(-1/2) J^T: row scaling of J^T.
        JWT = np.multiply(JT.T, inv_sqrt_w, out=self._JWT.T).T
        B = np.dot(JWT.T, JWT, out=self._B)  # J_W J_W^T
        if lam > 0.0:
            B += (lam * lam) * self._eye
        if qdot0 is None:
            theta_w = JWT @ _solve_spd(B, rhs)
        else:
            z = np.asarray(qdot0, dtype=float) / inv_sqrt_w  # W^(1/2) qdot0
            y = _solve_spd(B, np.column_stack((rhs, JWT.T @ z)))
            theta_w = JWT @ y[:, 0] + z - JWT @ y[:, 1]
        return inv_sqrt_w * theta_w, lam, sigma

    def step(
        self,
        q: Sequence[float],
        T_desired: np.ndarray,
        twist_desired: Sequence[float],
        qdot_previous: Sequence[float] | None,
        qdot0: Sequence[float] | None = None,
    ) -> StepResult:
        """One CLIK cycle: joint velocities (rad/s) that move the TCP along twist_desired
        while pulling it onto T_desired, xdot = twist_desired + K e (paper eqs. 7-10).

        `q` (rad) and `qdot_previous` (rad/s, the last command; None = at rest) set the
        weights; `qdot0` an optional null-space velocity (no effect for 6 joints on a 6-D
        task unless damped). Never raises on numbers: a non-finite input gives qdot = 0,
        scale 0.0, and NaN for damping, sigma_min and the error: the caller's cue to stop
        and latch a fault. Not reentrant (work buffers): one solver per thread.
        """
        cfg = self.config
        qf = _floats(q)
        previous = [0.0] * self._n if qdot_previous is None else _floats(qdot_previous)
        # cos(inf) raises: q must be finite before the chain is walked. T_desired and the
        # twist reach xdot, checked below.
        if not math.isfinite(sum(qf) + sum(previous)):
            return self._stopped()
        goal = np.asarray(T_desired, dtype=float).tolist()
        twist = _floats(twist_desired)
        R, p, columns = self.kinematics.walk_floats(qf)
        err = pose_error(R, p, goal)
        kp, ko = cfg.position_gain, cfg.orientation_gain
        xdot = [
            twist[0] + kp * err[0],
            twist[1] + kp * err[1],
            twist[2] + kp * err[2],
            twist[3] + ko * err[3],
            twist[4] + ko * err[4],
            twist[5] + ko * err[5],
        ]
        if not math.isfinite(sum(xdot)):
            return self._stopped()
        weights = self._weighting(qf, previous)
        qdot, lam, sigma = self.weighted_dls(columns, xdot, weights, qdot0)
        # Direction-preserving scaling: one factor for all joints, so the TCP keeps its
        # path and only slows down.
        scale = 1.0
        for v, vmax in zip(qdot.tolist(), self._vmax, strict=True):
            if v * scale > vmax or -v * scale > vmax:
                scale = vmax / abs(v)
            elif v != v:  # NaN: a non-finite qdot0
                return self._stopped()
        if scale < 1.0:
            qdot *= scale
        return StepResult(qdot, np.array(weights), lam, sigma, scale, np.array(err))

    def _stopped(self) -> StepResult:
        nan = math.nan
        return StepResult(
            np.zeros(self._n), np.ones(self._n), nan, nan, 0.0, np.full(6, nan, dtype=float)
        )

    def solve(
        self,
        T_goal: np.ndarray,
        q_seed: Sequence[float],
        *,
        position_tolerance_m: float = 1e-3,
        rotation_tolerance_rad: float = math.radians(0.1),
        max_iterations: int = 100,
        limit_margin_rad: float = 0.0,
    ) -> IkResult:
        """Joint angles (rad) putting the TCP at T_goal (4x4, base frame, m).

        Damped Newton steps with the same weighted pseudo-inverse as `step`, joints held
        in [lower + margin, upper - margin]; retried from deterministic alternative seeds
        (see ik/position.py). Never raises: bad input, an unreachable goal or no
        convergence come back as success False with a reason.
        """
        return solve_position(
            self,
            T_goal,
            q_seed,
            position_tolerance_m=position_tolerance_m,
            rotation_tolerance_rad=rotation_tolerance_rad,
            max_iterations=max_iterations,
            limit_margin_rad=limit_margin_rad,
        )


def _floats(values: Sequence[float]) -> list[float]:
    return values.tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]


def _solve_spd(B: np.ndarray, rhs: Sequence[float] | np.ndarray) -> np.ndarray:
    """B x = rhs for symmetric positive definite B (Cholesky: LAPACK dposv straight from
    scipy, numpy.linalg.solve costs 3-4x more at 6x6). Falls back to least squares when B
    is not numerically positive definite (undamped with extreme weights)."""
    _, x, info = lapack.dposv(B, rhs)
    if info == 0:
        return x
    return np.linalg.lstsq(B, rhs, rcond=None)[0]
