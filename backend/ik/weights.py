"""The weights and the damping of the WDLS inverse kinematics (paper eqs. 7-10).

`W = W_PL W_VL` is diagonal: W_PL discourages motion toward the joint position limits
(Chan & Dubey 1995), W_VL motion of joints already near their velocity limits. The
damping lambda fades in near singularities only, so away from them the solution is the
exact weighted pseudo-inverse. Scalar functions on Python floats: they run per joint in
every control cycle, where numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.linalg import lapack

# A weight cap: at (or beyond) a limit |dH/dq| is infinite, and W^(-1/2) = 0 would be fine
# but an inf would poison the products; 1e8 already freezes the joint (gain 1e-4).
MAX_WEIGHT = 1e8
# W_VL saturates here: rho = 1 would divide by zero, and a joint at its velocity limit
# should be discouraged, not frozen.
RHO_MAX = 0.95


class JointWeighting:
    """Diagonal of W = W_PL W_VL (paper eq. 10) for fixed limits, dimensionless.

    W_PL (Chan & Dubey 1995): with H = (u - l)^2 / (4 (u - q)(q - l)),
        dH/dq = (u - l)^2 (2q - u - l) / (4 (u - q)^2 (q - l)^2),
    w_PL = 1 + |dH/dq| while moving toward a limit, sign(qdot_previous) dH/dq > 0
    (Chan & Dubey test the change of |dH/dq|; the velocity sign says the same without
    keeping the last gradient), else 1. A joint at rest, or without finite limits, gets 1.

    W_VL: w_VL = 1 + (rho / (1 - rho))^2 with rho = min(|qdot_previous| / qdot_max,
    RHO_MAX), the joint's use of its speed range: 1.11 at rho = 0.25, 10 at 0.75, 362 at
    0.95. It shifts motion to joints with speed to spare before the direction-preserving
    scaling has to slow every joint.

    Each weight is capped at MAX_WEIGHT. Per-joint constants are precomputed and the
    arithmetic is inlined on plain floats: this runs for every joint in every cycle.
    """

    def __init__(
        self,
        lower: Sequence[float],
        upper: Sequence[float],
        velocity_limits: Sequence[float],
        *,
        use_joint_limit_weight: bool = True,
        use_velocity_weight: bool = True,
    ) -> None:
        self._joints = []
        for lo, hi, vmax in zip(lower, upper, velocity_limits, strict=True):
            lo, hi, vmax = float(lo), float(hi), float(vmax)
            limited = use_joint_limit_weight and math.isfinite(lo) and math.isfinite(hi)
            speed = use_velocity_weight and math.isfinite(vmax) and vmax > 0.0
            self._joints.append(
                (limited, lo, hi, (hi - lo) ** 2, hi + lo, 1.0 / vmax if speed else 0.0)
            )

    def __call__(self, q: Sequence[float], qdot_previous: Sequence[float]) -> list[float]:
        """Weights for joint angles q (rad) and the previous joint velocity (rad/s)."""
        weights = []
        for (limited, lo, hi, span2, both, inv_vmax), qi, vi in zip(
            self._joints, q, qdot_previous, strict=True
        ):
            w = 1.0
            if limited and vi != 0.0:
                side = 2.0 * qi - both  # the sign of dH/dq: the denominator is a square
                if side * vi > 0.0:
                    gap = (hi - qi) * (qi - lo)
                    # At or past a limit (gap <= 0) H means nothing and the push must stop:
                    # the cap freezes the joint. Inside, the formula of the docstring.
                    w = 1.0 + span2 * abs(side) / (4.0 * gap * gap) if gap > 0.0 else MAX_WEIGHT
            if inv_vmax:
                rho = abs(vi) * inv_vmax
                if rho > RHO_MAX:
                    rho = RHO_MAX
                ratio = rho / (1.0 - rho)
                w *= 1.0 + ratio * ratio
            weights.append(w if w < MAX_WEIGHT else MAX_WEIGHT)
        return weights


def joint_weights(
    q: Sequence[float],
    qdot_previous: Sequence[float],
    lower: Sequence[float],
    upper: Sequence[float],
    velocity_limits: Sequence[float],
    *,
    use_joint_limit_weight: bool = True,
    use_velocity_weight: bool = True,
) -> np.ndarray:
    """Diagonal of W = W_PL W_VL for one configuration (see JointWeighting)."""
    weighting = JointWeighting(
        lower,
        upper,
        velocity_limits,
        use_joint_limit_weight=use_joint_limit_weight,
        use_velocity_weight=use_velocity_weight,
    )
    return np.array(weighting(q, qdot_previous))


def joint_limit_gradient(q: float, lower: float, upper: float) -> float:
    """dH/dq (1/rad) of Chan & Dubey's H = (u - l)^2 / (4 (u - q)(q - l)) for one joint.

    Zero at mid-range, growing without bound toward either limit; +-inf at or past a
    limit (pointing outward), zero for a joint without finite limits. For analysis and
    tests; the cycle uses JointWeighting.
    """
    if not (math.isfinite(lower) and math.isfinite(upper)):
        return 0.0
    span = upper - lower
    gap = (upper - q) * (q - lower)
    if gap <= 0.0:
        return math.inf if q >= upper else -math.inf
    return span * span * (2.0 * q - upper - lower) / (4.0 * gap * gap)


def joint_limit_weight(q: float, qdot_previous: float, lower: float, upper: float) -> float:
    """One W_PL entry (see joint_weights), >= 1."""
    return float(
        joint_weights(
            [q], [qdot_previous], [lower], [upper], [math.inf], use_velocity_weight=False
        )[0]
    )


def velocity_weight(qdot_previous: float, velocity_limit: float) -> float:
    """One W_VL entry (see joint_weights), >= 1."""
    return float(
        joint_weights(
            [0.0], [qdot_previous], [-1.0], [1.0], [velocity_limit], use_joint_limit_weight=False
        )[0]
    )


def damping(sigma_min: float, epsilon: float, lambda_max: float) -> float:
    """Damping lambda (paper eq. 8): 0 if sigma_min >= epsilon, else
    lambda^2 = lambda_max^2 (1 - (sigma_min / epsilon)^2), reaching lambda_max at a
    singularity. sigma_min and epsilon in the units of the unit-scaled Jacobian."""
    if sigma_min >= epsilon:
        return 0.0
    ratio = sigma_min / epsilon
    return lambda_max * math.sqrt(1.0 - ratio * ratio)


def unit_scaled(jacobian: np.ndarray, length_scale_m: float) -> np.ndarray:
    """The Jacobian with its linear rows divided by a characteristic length (m), so that
    all six rows are in rad/s per rad/s and singular values compare across units."""
    scaled = np.array(jacobian, dtype=float)
    scaled[:3] /= length_scale_m
    return scaled


def smallest_singular_value(jacobian_scaled: np.ndarray) -> float:
    """sigma_min of a 6 x n Jacobian: sqrt of the smallest eigenvalue of its Gram matrix.

    LAPACK dsyevd straight from scipy: about 3x faster than numpy.linalg.svd on 6x6
    (wrapper overhead dominates at this size). Squaring the condition number is harmless
    here: sigma_min only has to be resolved down to a fraction of epsilon (~1e-2).
    """
    J = jacobian_scaled
    gram = J @ J.T if J.shape[0] <= J.shape[1] else J.T @ J
    return smallest_singular_value_of_gram(gram)


def smallest_singular_value_of_gram(gram: np.ndarray) -> float:
    """sqrt(smallest eigenvalue) of a symmetric J J^T (may be overwritten)."""
    eigenvalues, _, info = lapack.dsyevd(gram, compute_v=0, overwrite_a=1)
    if info != 0:
        # Non-finite input or no convergence: report a singularity, full damping follows.
        return 0.0
    return math.sqrt(max(float(eigenvalues[0]), 0.0))
