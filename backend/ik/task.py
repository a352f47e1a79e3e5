"""The task-space error that both the CLIK step and the position solve drive to zero."""

from __future__ import annotations

import math
from collections.abc import Sequence

from backend.kinematics.rotations import log_so3


def pose_error(
    R: Sequence[float], p: Sequence[float], goal: Sequence[Sequence[float]]
) -> list[float]:
    """6-D error [p_d - p (m); log(R_d R^T) (rad, base frame)].

    R: the current rotation, row-major 9 floats; p: position (m); goal: the 4x4 desired
    pose as nested rows. Plain floats: this runs in every control cycle.
    """
    (d00, d01, d02, dx), (d10, d11, d12, dy), (d20, d21, d22, dz) = goal[0], goal[1], goal[2]
    a, b, c, d, e, f, g, h, i = R
    # R_d R^T: row j of R_d dotted with row k of R.
    rot = log_so3(
        (
            d00 * a + d01 * b + d02 * c,
            d00 * d + d01 * e + d02 * f,
            d00 * g + d01 * h + d02 * i,
            d10 * a + d11 * b + d12 * c,
            d10 * d + d11 * e + d12 * f,
            d10 * g + d11 * h + d12 * i,
            d20 * a + d21 * b + d22 * c,
            d20 * d + d21 * e + d22 * f,
            d20 * g + d21 * h + d22 * i,
        )
    )
    return [dx - p[0], dy - p[1], dz - p[2], *rot]


def norms(error: Sequence[float]) -> tuple[float, float]:
    """(|position error| m, |rotation error| rad) of a 6-D error."""
    ex, ey, ez, rx, ry, rz = error
    return math.sqrt(ex * ex + ey * ey + ez * ez), math.sqrt(rx * rx + ry * ry + rz * rz)
