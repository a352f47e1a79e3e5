"""Small rotation helpers: URDF roll-pitch-yaw, 3x3 products and Rodrigues on row-major
9-tuples of floats (the chain walk's representation), and the SO(3) logarithm. Radians."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# Below this angle (rad) theta / sin(theta) uses its series: the division loses digits.
_SMALL_ANGLE_RAD = 1e-4
# Above this angle (rad) the axis comes from the symmetric part of R: the antisymmetric
# part shrinks like sin(theta) and its direction is lost in rounding near pi.
_NEAR_PI_RAD = math.radians(150.0)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3x3 rotation of a URDF origin: fixed axes x, y, z, i.e. Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def mul_rot(r: tuple[float, ...], m: Sequence[float]) -> tuple[float, ...]:
    """Row-major 3x3 product r @ m (9-tuples)."""
    a, b, c, d, e, f, g, h, i = r
    return (
        a * m[0] + b * m[3] + c * m[6],
        a * m[1] + b * m[4] + c * m[7],
        a * m[2] + b * m[5] + c * m[8],
        d * m[0] + e * m[3] + f * m[6],
        d * m[1] + e * m[4] + f * m[7],
        d * m[2] + e * m[5] + f * m[8],
        g * m[0] + h * m[3] + i * m[6],
        g * m[1] + h * m[4] + i * m[7],
        g * m[2] + h * m[5] + i * m[8],
    )


def axis_rotation(u: tuple[float, ...], angle: float) -> tuple[float, ...]:
    """Row-major Rodrigues rotation by `angle` (rad) about the unit axis u."""
    x, y, z = u
    c, s = math.cos(angle), math.sin(angle)
    k = 1.0 - c
    return (
        c + x * x * k,
        x * y * k - z * s,
        x * z * k + y * s,
        y * x * k + z * s,
        c + y * y * k,
        y * z * k - x * s,
        z * x * k - y * s,
        z * y * k + x * s,
        c + z * z * k,
    )


def log_so3(m: Sequence[float]) -> tuple[float, float, float]:
    """Rotation vector (rad) of a row-major 3x3 rotation matrix given as 9 floats.

    Angle from atan2(|antisymmetric part|, (trace - 1) / 2), accurate over [0, pi]; the
    axis from the antisymmetric part, or near pi from the symmetric part (R + R^T)/2 -
    cos(theta) I = (1 - cos(theta)) u u^T with the sign taken from the antisymmetric part.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01  # 2 sin(theta) u
    s2 = math.sqrt(wx * wx + wy * wy + wz * wz)
    cos_t = 0.5 * (m00 + m11 + m22 - 1.0)
    theta = math.atan2(0.5 * s2, cos_t)
    if theta < _NEAR_PI_RAD:
        # theta / (2 sin theta), its series for tiny angles (1/2 + theta^2/12).
        k = 0.5 + theta * theta / 12.0 if theta < _SMALL_ANGLE_RAD else theta / s2
        return (k * wx, k * wy, k * wz)
    one_minus_cos = 1.0 - cos_t
    diag = (m00 - cos_t, m11 - cos_t, m22 - cos_t)
    j = max(range(3), key=diag.__getitem__)  # the largest |u_j| is the best conditioned
    uj = math.sqrt(max(diag[j], 0.0) / one_minus_cos)
    sym = ((m00, m01 + m10, m02 + m20), (m01 + m10, m11, m12 + m21), (m02 + m20, m12 + m21, m22))
    u = [0.5 * sym[j][k] / (one_minus_cos * uj) for k in range(3)]
    u[j] = uj
    # Both signs of u describe a rotation by pi; below pi the antisymmetric part decides.
    if u[0] * wx + u[1] * wy + u[2] * wz < 0.0:
        u = [-v for v in u]
    norm = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    k = theta / norm
    return (k * u[0], k * u[1], k * u[2])
