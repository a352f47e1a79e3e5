"""Position-level IK on the WDLS pieces: damped Newton steps, joint limits, retries.

Each iteration takes the 6-D pose error (capped, so a far goal is approached in steps the
linearisation can be trusted for), maps it through the weighted damped pseudo-inverse of
paper eqs. 7-10, caps the joint change, and clamps into [lower + margin, upper - margin].
Near a singularity the damping keeps steps finite; away from one the step is Newton's.
A failed attempt is retried from deterministic alternative seeds (`_starts`).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import weights as wt
from .inputs import validate
from .task import norms, pose_error

if TYPE_CHECKING:
    from backend.kinematics import ArmKinematics

    from .wdls import WdlsSolver

# Give up on an attempt whose error has not shrunk by this factor within _STALL_ITERATIONS:
# a converging Newton iteration gains far more, so the time is better spent on a new seed.
_STALL_FACTOR = 0.99
_STALL_ITERATIONS = 12
# Grid postures tried after the seed fails (see seeds.py).
_TABLE_SEEDS = 3


class IkOutcome(enum.Enum):
    """How a solve ended, for programs; `IkResult.reason` says it for people."""

    CONVERGED = "converged"
    BAD_INPUT = "bad_input"  # a goal, seed, tolerance or margin that is not allowed
    NO_RANGE = "no_range"  # the limit margin leaves a joint no range
    OUT_OF_REACH = "out_of_reach"  # the goal is farther from the shoulder than the arm reaches
    AT_LIMIT = "at_limit"  # the best attempt ended held at a joint limit
    NOT_CONVERGED = "not_converged"  # the iterations ran out


@dataclass(frozen=True)
class IkResult:
    """Outcome of a position-level solve; returned, never raised.

    `q` (rad) is the solution, or the best attempt on failure; `iterations` counts Newton
    iterations over all attempts; residuals are |position error| (m) and |rotation
    vector| (rad) at `q` (NaN when the input was refused before any attempt); `reason`
    is "converged" or says what went wrong, `outcome` the same as a code.
    """

    success: bool
    q: np.ndarray
    iterations: int
    position_residual_m: float
    rotation_residual_rad: float
    reason: str
    outcome: IkOutcome = IkOutcome.CONVERGED


@dataclass
class _Attempt:
    q: list[float]
    iterations: int
    position_m: float
    rotation_rad: float
    converged: bool
    held: list[tuple[int, str]]  # (joint index, "lower" / "upper") clamped in the last step


def solve_position(
    solver: WdlsSolver,
    T_goal: np.ndarray,
    q_seed: Sequence[float],
    *,
    position_tolerance_m: float,
    rotation_tolerance_rad: float,
    max_iterations: int,
    limit_margin_rad: float,
) -> IkResult:
    """See WdlsSolver.solve."""
    kin = solver.kinematics
    checked = validate(
        kin.n, T_goal, q_seed, position_tolerance_m, rotation_tolerance_rad, max_iterations
    )
    if isinstance(checked, str):
        return _failure(kin.n, q_seed, checked, IkOutcome.BAD_INPUT)
    goal, seed = checked
    if not (math.isfinite(limit_margin_rad) and limit_margin_rad >= 0.0):
        why = f"limit_margin_rad must be >= 0, got {limit_margin_rad}"
        return _failure(kin.n, seed, why, IkOutcome.BAD_INPUT)
    lo = [v + limit_margin_rad for v in kin.lower.tolist()]
    hi = [v - limit_margin_rad for v in kin.upper.tolist()]
    for k, (a, b) in enumerate(zip(lo, hi, strict=True)):
        if a > b:
            reason = f"limit_margin_rad {limit_margin_rad} leaves no range for {_name(kin, k)}"
            return _failure(kin.n, seed, reason, IkOutcome.NO_RANGE)
    distance = math.dist([row[3] for row in goal[:3]], kin.shoulder_m.tolist())
    if distance > kin.reach_m + position_tolerance_m:
        reason = f"goal out of reach: {distance:.2f} m from the shoulder, reach {kin.reach_m:.2f} m"
        return _failure(kin.n, seed, reason, IkOutcome.OUT_OF_REACH)
    tolerances = (position_tolerance_m, rotation_tolerance_rad)
    continuous = kin.continuous.tolist()
    total = 0
    best: _Attempt | None = None
    for start in _starts(solver, goal, seed, lo, hi, continuous):
        attempt = _newton(solver, goal, start, lo, hi, tolerances, max_iterations)
        total += attempt.iterations
        if attempt.converged:
            q = _near(attempt.q, seed, continuous)
            return IkResult(True, q, total, attempt.position_m, attempt.rotation_rad, "converged")
        if best is None or _score(attempt, tolerances) < _score(best, tolerances):
            best = attempt
    assert best is not None  # _starts always yields the seed itself
    residual = f"{best.position_m * 1e3:.1f} mm, {math.degrees(best.rotation_rad):.2f} deg"
    if best.held:
        k, side = best.held[0]
        reason = f"{_name(kin, k)} held at its {side} limit (residual {residual})"
        outcome = IkOutcome.AT_LIMIT
    else:
        reason = f"did not converge in {max_iterations} iterations (best residual {residual})"
        outcome = IkOutcome.NOT_CONVERGED
    q = _near(best.q, seed, continuous)
    return IkResult(False, q, total, best.position_m, best.rotation_rad, reason, outcome)


def _newton(
    solver: WdlsSolver,
    goal: list[list[float]],
    start: list[float],
    lo: list[float],
    hi: list[float],
    tolerances: tuple[float, float],
    max_iterations: int,
) -> _Attempt:
    """One attempt from `start`: at most max_iterations damped Newton steps."""
    cfg = solver.config
    kin = solver.kinematics
    n = kin.n
    # W_PL against the clamp bounds; no W_VL: there are no velocities at the position level.
    weighting = wt.JointWeighting(
        lo,
        hi,
        kin.velocity_limits,
        use_joint_limit_weight=cfg.use_joint_limit_weight,
        use_velocity_weight=False,
    )
    inv_length = 1.0 / cfg.length_scale_m
    q = list(start)
    previous = [0.0] * n  # the last step sets W_PL's direction, as qdot does in step()
    held: list[tuple[int, str]] = []
    best_size, since_best = math.inf, 0
    it = 0
    while True:
        R, p, columns = kin.walk_floats(q)
        err = pose_error(R, p, goal)
        pos, rot = norms(err)
        if pos <= tolerances[0] and rot <= tolerances[1]:
            return _Attempt(q, it, pos, rot, True, [])
        # Progress in tolerance units, so metres and radians weigh alike.
        size = pos / tolerances[0] + rot / tolerances[1]
        if size < _STALL_FACTOR * best_size:
            best_size, since_best = size, 0
        else:
            since_best += 1
        if it >= max_iterations or since_best >= _STALL_ITERATIONS:
            return _Attempt(q, it, pos, rot, False, held)
        it += 1
        # Cap the error the step aims to remove: the linear model only holds nearby.
        sp = min(1.0, cfg.max_step_position_m / pos) if pos > 0.0 else 1.0
        sr = min(1.0, cfg.max_step_rotation_rad / rot) if rot > 0.0 else 1.0
        rhs = [err[0] * sp, err[1] * sp, err[2] * sp, err[3] * sr, err[4] * sr, err[5] * sr]
        fade = min(1.0, (pos * inv_length + rot) / cfg.solve_damping_error)
        weights = weighting(q, previous)
        floor = cfg.solve_damping_floor
        dq = solver.weighted_dls(columns, rhs, weights, None, fade, floor)[0].tolist()
        largest = max(map(abs, dq))
        if largest > cfg.max_step_joint_rad:
            shrink = cfg.max_step_joint_rad / largest
            dq = [v * shrink for v in dq]
        held = []
        moved = False
        for k in range(n):
            target = q[k] + dq[k]
            if target < lo[k]:
                target = lo[k]
                held.append((k, "lower"))
            elif target > hi[k]:
                target = hi[k]
                held.append((k, "upper"))
            moved = moved or target != q[k]
            q[k] = target
        # W_PL's direction: the intended step, so a joint pinned at a bound and still
        # pushing keeps its capped weight (its actual motion would read as "at rest").
        previous = dq
        if not moved:  # every joint pinned: no later iteration can differ
            return _Attempt(q, it, pos, rot, False, held)


def _starts(
    solver: WdlsSolver,
    goal: list[list[float]],
    seed: list[float],
    lo: list[float],
    hi: list[float],
    continuous: list[bool],
) -> Iterator[list[float]]:
    """Deterministic starts, lazily: the seed; the seed with the wrist rolled half a
    turn; the grid postures nearest the goal (seeds.py); the mid-range posture.

    A half roll is the only wrist flip within the limits (the classic flip q4 + pi,
    pi - q5, q6 + pi leaves the +-60 / +-67 deg pitch and yaw ranges); it rescues goals
    whose roll error is near pi, where Newton's direction is ambiguous.
    """

    def inside(q: Sequence[float]) -> list[float]:
        return [min(max(float(v), a), b) for v, a, b in zip(q, lo, hi, strict=True)]

    clamped = inside(seed)
    yield clamped
    if any(continuous):
        yield [v + math.pi if c else v for v, c in zip(clamped, continuous, strict=True)]
    for q in solver.seed_table.nearest(np.array(goal), _TABLE_SEEDS, solver.config.length_scale_m):
        yield inside(q)
    yield [
        v if c else 0.5 * (a + b) for v, a, b, c in zip(clamped, lo, hi, continuous, strict=True)
    ]


def _near(q: list[float], seed: list[float], continuous: list[bool]) -> np.ndarray:
    """q with every continuous joint wrapped to within pi of the seed (same pose)."""
    out = list(q)
    for k, c in enumerate(continuous):
        if c:
            out[k] = seed[k] + math.remainder(q[k] - seed[k], 2.0 * math.pi)
    return np.array(out, dtype=float)


def _score(attempt: _Attempt, tolerances: tuple[float, float]) -> float:
    return attempt.position_m / tolerances[0] + attempt.rotation_rad / tolerances[1]


def _name(kin: ArmKinematics, k: int) -> str:
    return f"joint {k + 1} ({kin.names[k]})"


def _failure(n: int, q_seed: object, reason: str, outcome: IkOutcome) -> IkResult:
    """A failed result that echoes the seed when it is usable, else zeros."""
    try:
        q = np.array(q_seed, dtype=float).reshape(n)
    except (TypeError, ValueError):
        q = np.zeros(n)
    if not np.isfinite(q).all():
        q = np.zeros(n)
    return IkResult(False, q, 0, math.nan, math.nan, reason, outcome)
