"""Up-front checks of a position-level IK request: messages say what is wrong and what is
allowed, so the solver can return them as reasons instead of raising."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# Rotation matrices of a goal must be orthonormal to this tolerance (on R^T R - I, entrywise).
_ORTHONORMAL_TOL = 1e-6


def validate(
    n: int,
    T_goal: object,
    q_seed: object,
    position_tolerance_m: float,
    rotation_tolerance_rad: float,
    max_iterations: int,
) -> tuple[list[list[float]], list[float]] | str:
    """(goal rows, seed floats), or a message saying what is wrong and what is allowed.

    Plain-float checks: numpy's allclose and det cost more than a whole Newton iteration.
    """
    try:
        T = np.asarray(T_goal, dtype=float)
        q = np.asarray(q_seed, dtype=float)
    except (TypeError, ValueError) as exc:
        return f"T_goal and q_seed must be numeric arrays ({exc})"
    if T.shape != (4, 4):
        return f"T_goal must be a 4x4 homogeneous transform, got shape {T.shape}"
    if q.shape != (n,):
        return f"q_seed must hold {n} joint angles, got shape {q.shape}"
    rows, seed = T.tolist(), q.tolist()
    if not all(math.isfinite(v) for row in rows for v in row):
        return "T_goal contains NaN or inf"
    if not all(math.isfinite(v) for v in seed):
        return "q_seed contains NaN or inf"
    c0, c1, c2 = ([row[k] for row in rows[:3]] for k in range(3))
    gram = [_dot(c0, c0) - 1.0, _dot(c1, c1) - 1.0, _dot(c2, c2) - 1.0]
    gram += [_dot(c0, c1), _dot(c1, c2), _dot(c0, c2)]
    det = _dot(
        c0,
        [
            c1[1] * c2[2] - c1[2] * c2[1],
            c1[2] * c2[0] - c1[0] * c2[2],
            c1[0] * c2[1] - c1[1] * c2[0],
        ],
    )
    rigid = max(map(abs, gram)) <= _ORTHONORMAL_TOL and det > 0.0
    if not rigid or rows[3] != [0.0, 0.0, 0.0, 1.0]:
        return "T_goal must be a rigid transform: orthonormal rotation, bottom row 0 0 0 1"
    for name, value in (
        ("position_tolerance_m", position_tolerance_m),
        ("rotation_tolerance_rad", rotation_tolerance_rad),
    ):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
            return f"{name} must be a finite number > 0, got {value!r}"
    if isinstance(max_iterations, bool) or not (
        isinstance(max_iterations, int) and max_iterations >= 1
    ):
        return f"max_iterations must be an integer >= 1, got {max_iterations!r}"
    return rows, seed


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
