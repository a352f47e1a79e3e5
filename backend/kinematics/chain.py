"""Forward kinematics and the geometric Jacobian of the UW3 arm, read from `uw3.urdf`.

The chain runs from `base_link` through the revolute/continuous arm joints to the TCP
(the fixed joint `tcp_fixed`; the default arm: docs/emulator.md). Lengths in metres,
angles in radians, poses as 4x4 homogeneous transforms of the child frame in the base frame.

`fk_and_jacobian` runs in every control cycle (the WDLS step, paper eqs. 7-10), so the
chain is walked in plain Python floats: for 3x3 rotations, per-call numpy overhead
(1-2 us per tiny operation) costs more than the arithmetic itself. Joint origins are
precomputed once, rotations about a coordinate axis (all of the UW3's) take a fast path
that only mixes two columns, and general axes or origin rotations stay supported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from protocol.urdf import Joint, Origin, Robot, load_robot

from .rotations import axis_rotation, log_so3, mul_rot, rpy_matrix

BASE_LINK = "base_link"
TCP_LINK = "tcp"

# Per joint: (translation kind: 0/1/2 along that axis only, 3 general, -1 none; tx, ty,
# tz; origin rotation row-major or None; axis: 0/1/2 for +x/+y/+z, -1 any other; the
# unit axis (ux, uy, uz)).
_JointSpec = tuple[int, float, float, float, tuple[float, ...] | None, int, tuple[float, ...]]


def _chain_to(robot: Robot, tip: str, base: str) -> list[Joint]:
    """The joints from `base` to `tip`, base first (a URDF is a tree: follow parents)."""
    by_child = {j.child: j for j in robot.joints}
    chain: list[Joint] = []
    link = tip
    while link != base:
        joint = by_child.get(link)
        if joint is None:
            raise ValueError(f"link {tip!r} is not below {base!r} in robot {robot.name!r}")
        chain.append(joint)
        link = joint.parent
    return chain[::-1]


def _origin_matrix(origin: Origin) -> np.ndarray:
    """4x4 transform of a URDF <origin> (xyz in m, rpy in rad, fixed axes x-y-z)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(*origin.rpy)
    T[:3, 3] = origin.xyz
    return T


def _translation(t: Sequence[float]) -> tuple[int, float, float, float]:
    """(kind, tx, ty, tz): kind 0/1/2 if only that component is non-zero, 3 if several,
    -1 if none. Most links run along one axis, and a third of the products is cheaper."""
    t = [float(v) for v in t]
    along = [k for k in range(3) if t[k] != 0.0]
    kind = -1 if not along else along[0] if len(along) == 1 else 3
    return (kind, t[0], t[1], t[2])


def _rotation_or_none(R: np.ndarray) -> tuple[float, ...] | None:
    return None if np.array_equal(R, np.eye(3)) else tuple(float(v) for v in R.ravel())


def _spec(T_origin: np.ndarray, axis: Sequence[float]) -> _JointSpec:
    """Precompute one joint: its (folded) origin and the fastest form of its axis."""
    u = np.asarray(axis, dtype=float)
    norm = float(np.linalg.norm(u))
    if not norm > 0.0:
        raise ValueError(f"joint axis {tuple(axis)} has no direction")
    u = u / norm
    index = -1  # -1: Rodrigues; a negative coordinate axis is rare enough to take it too
    for k in range(3):
        if u[k] == 1.0:
            index = k
    return (
        *_translation(T_origin[:3, 3]),
        _rotation_or_none(T_origin[:3, :3]),
        index,
        tuple(float(v) for v in u),
    )


def _frame(r: Sequence[float], p: Sequence[float]) -> np.ndarray:
    a, b, c, d, e, f, g, h, i = r
    return np.array(
        [[a, b, c, p[0]], [d, e, f, p[1]], [g, h, i, p[2]], [0.0, 0.0, 0.0, 1.0]], dtype=float
    )


class ArmKinematics:
    """Serial-chain kinematics of the arm joints, base frame = `base_link`.

    Attributes: `n` joints named `names` (base to wrist); `lower`, `upper` position limits
    (rad, -inf/+inf for a continuous joint), `velocity_limits` (rad/s), `continuous`.
    """

    def __init__(
        self, joints: Sequence[Joint], origins: Sequence[np.ndarray], tip: np.ndarray
    ) -> None:
        """Build from the movable joints, their 4x4 origins and the TCP offset; prefer `from_urdf`.

        `origins[k]` is joint k's origin with any fixed transform since joint k-1 folded in;
        `tip` is the 4x4 transform from the last joint's child link to the TCP.
        """
        self.n = len(joints)
        self.names = [j.name for j in joints]
        self.continuous = np.array([j.continuous for j in joints], dtype=bool)
        self.lower = np.array([j.lower for j in joints], dtype=float)
        self.upper = np.array([j.upper for j in joints], dtype=float)
        self.velocity_limits = np.array([j.velocity for j in joints], dtype=float)
        # Read-only: solvers copy them once, so a later in-place edit would go unnoticed.
        for array in (self.continuous, self.lower, self.upper, self.velocity_limits):
            array.flags.writeable = False
        self._specs = [_spec(T, j.axis) for T, j in zip(origins, joints, strict=True)]
        self._tip = (*_translation(tip[:3, 3]), _rotation_or_none(tip[:3, :3]))
        # Reach: every offset after joint 1's origin at full length (triangle inequality).
        offsets = [np.linalg.norm(T[:3, 3]) for T in origins[1:]] + [np.linalg.norm(tip[:3, 3])]
        self._reach = float(sum(offsets))
        self._shoulder = np.array(origins[0][:3, 3] if len(origins) else np.zeros(3), dtype=float)

    @classmethod
    def from_urdf(
        cls, robot: Robot | None = None, *, base: str = BASE_LINK, tip: str = TCP_LINK
    ) -> ArmKinematics:
        """The chain from `base` to `tip` of `robot` (default: `protocol/uw3.urdf`).

        Fixed joints along the way are folded into the next joint's origin (or the TCP
        offset). Raises ValueError for a prismatic joint in the chain (the arm has none).
        """
        robot = robot if robot is not None else load_robot()
        movable: list[Joint] = []
        origins: list[np.ndarray] = []
        pending = np.eye(4)  # fixed transforms waiting for the next movable joint
        for joint in _chain_to(robot, tip, base):
            T = _origin_matrix(joint.origin)
            if joint.type == "fixed":
                pending = pending @ T
            elif joint.type in ("revolute", "continuous"):
                movable.append(joint)
                origins.append(pending @ T)
                pending = np.eye(4)
            else:
                raise ValueError(f"joint {joint.name!r} of type {joint.type!r} is not supported")
        return cls(movable, origins, pending)

    @property
    def reach_m(self) -> float:
        """Sum of link lengths from joint 1's origin (on its axis) to the TCP, m."""
        return self._reach

    @property
    def shoulder_m(self) -> np.ndarray:
        """Joint 1's origin in the base frame, m: the centre of the reach sphere."""
        return self._shoulder.copy()

    # One unrolled loop on purpose: the IK calls it every cycle, and helper calls per
    # joint cost more than the arithmetic (see the module docstring).
    def _walk(self, q: Sequence[float], jacobian: bool, frames: list | None) -> tuple:  # noqa: C901
        """Walk the chain once: (R row-major 9-tuple, p 3-tuple, J or None).

        J comes column after column (column-major, 6 floats [v; omega] per joint, TCP,
        base frame): each joint's column is complete once the TCP position is known, and
        a transposed view serves numpy as well. `frames`, if given, receives (R, p) of
        every joint's child frame. Plain floats throughout (see the module docstring).
        """
        a = e = i = 1.0
        b = c = d = f = g = h = 0.0
        px = py = pz = 0.0
        axes = []  # (zx, zy, zz, ox, oy, oz): world axis and joint origin
        for (kind, tx, ty, tz, rot, k, u), qk in zip(self._specs, q, strict=True):
            # The origin's translation, expressed in the base frame.
            if kind == 0:
                px, py, pz = px + a * tx, py + d * tx, pz + g * tx
            elif kind == 1:
                px, py, pz = px + b * ty, py + e * ty, pz + h * ty
            elif kind == 2:
                px, py, pz = px + c * tz, py + f * tz, pz + i * tz
            elif kind == 3:
                px += a * tx + b * ty + c * tz
                py += d * tx + e * ty + f * tz
                pz += g * tx + h * ty + i * tz
            if rot is not None:
                a, b, c, d, e, f, g, h, i = mul_rot((a, b, c, d, e, f, g, h, i), rot)
            cq = math.cos(qk)
            sq = math.sin(qk)
            # The world axis is the axis' column of R; a rotation about a frame axis only
            # mixes the other two columns.
            if k == 0:
                axes.append((a, d, g, px, py, pz))
                b, c = cq * b + sq * c, cq * c - sq * b
                e, f = cq * e + sq * f, cq * f - sq * e
                h, i = cq * h + sq * i, cq * i - sq * h
            elif k == 1:
                axes.append((b, e, h, px, py, pz))
                c, a = cq * c + sq * a, cq * a - sq * c
                f, d = cq * f + sq * d, cq * d - sq * f
                i, g = cq * i + sq * g, cq * g - sq * i
            elif k == 2:
                axes.append((c, f, i, px, py, pz))
                a, b = cq * a + sq * b, cq * b - sq * a
                d, e = cq * d + sq * e, cq * e - sq * d
                g, h = cq * g + sq * h, cq * h - sq * g
            else:
                ux, uy, uz = u
                axes.append(
                    (
                        a * ux + b * uy + c * uz,
                        d * ux + e * uy + f * uz,
                        g * ux + h * uy + i * uz,
                        px,
                        py,
                        pz,
                    )
                )
                R = mul_rot((a, b, c, d, e, f, g, h, i), axis_rotation(u, qk))
                a, b, c, d, e, f, g, h, i = R
            if frames is not None:
                frames.append(((a, b, c, d, e, f, g, h, i), (px, py, pz)))
        kind, tx, ty, tz, rot = self._tip
        if kind >= 0:
            px += a * tx + b * ty + c * tz
            py += d * tx + e * ty + f * tz
            pz += g * tx + h * ty + i * tz
        R = (a, b, c, d, e, f, g, h, i)
        if rot is not None:
            R = mul_rot(R, rot)
        if not jacobian:
            return R, (px, py, pz), None
        columns: list[float] = []
        extend = columns.extend
        for zx, zy, zz, ox, oy, oz in axes:
            rx, ry, rz = px - ox, py - oy, pz - oz
            extend((zy * rz - zz * ry, zz * rx - zx * rz, zx * ry - zy * rx, zx, zy, zz))
        return R, (px, py, pz), columns

    def fk(self, q: Sequence[float]) -> np.ndarray:
        """4x4 pose of the TCP in the base frame for joint angles q (rad), m."""
        R, p, _ = self._walk(_floats(q), False, None)
        return _frame(R, p)

    def link_frames(self, q: Sequence[float]) -> list[np.ndarray]:
        """4x4 frames (base frame, m) of every joint's child link, then the TCP: n + 1."""
        frames: list = []
        R, p, _ = self._walk(_floats(q), False, frames)
        return [_frame(r, o) for r, o in frames] + [_frame(R, p)]

    def frames_3x4(self, q: Sequence[float]) -> np.ndarray:
        """Every frame of the chain as one (n + 2, 3, 4) array of [R | p] rows (base frame,
        m): the base itself, each joint's child link (as `link_frames`), then the TCP. One
        allocation instead of n + 1 matrices, for callers that place many solids on the
        chain per query (the collision model)."""
        frames: list = []
        R, p, _ = self._walk(_floats(q), False, frames)
        frames.append((R, p))
        flat = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        for r, o in frames:
            flat += (r[0], r[1], r[2], o[0], r[3], r[4], r[5], o[1], r[6], r[7], r[8], o[2])
        return np.array(flat).reshape(len(frames) + 1, 3, 4)

    def jacobian(self, q: Sequence[float]) -> np.ndarray:
        """6 x n geometric Jacobian of the TCP, base frame, rows [v (m/s); omega (rad/s)]."""
        return self.fk_and_jacobian(q)[1]

    def fk_and_jacobian(self, q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose (4x4) and 6 x n Jacobian in one pass over the chain (the cycle's hot path)."""
        R, p, columns = self._walk(_floats(q), True, None)
        return _frame(R, p), np.array(columns, dtype=float).reshape(self.n, 6).T.copy()

    def walk_floats(self, q: Sequence[float]) -> tuple:
        """Pose and Jacobian as plain floats: (R row-major 9-tuple, p 3-tuple, J as a flat
        column-major list of 6 n floats: J = array(columns).reshape(n, 6).T).

        For callers in the control cycle that go on computing in Python floats (the WDLS
        solver); q must already be a sequence of Python floats of length n.
        """
        return self._walk(q, True, None)


def _floats(q: Sequence[float]) -> list[float]:
    """q as Python floats: numpy scalars are several times slower in scalar arithmetic."""
    return q.tolist() if isinstance(q, np.ndarray) else [float(v) for v in q]


def axis_angle_error(R_desired: np.ndarray, R_actual: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, base frame) taking R_actual to R_desired: log(R_d R_a^T).

    The orientation part of the CLIK error (paper eq. 7 drives xdot with it). Robust near
    pi, where the axis comes from the symmetric part of the rotation.
    """
    Rd = np.asarray(R_desired, dtype=float)[:3, :3]
    Ra = np.asarray(R_actual, dtype=float)[:3, :3]
    return np.array(log_so3((Rd @ Ra.T).ravel().tolist()), dtype=float)
