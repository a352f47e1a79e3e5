"""How far a body's points can travel when the joints turn: the bound that lets the path
check cover a whole path from a few postures.

Turning joint i by an angle a moves a point along an arc of length a times its distance
from the joint's axis. So, whatever the other joints do along a straight joint-space step
dq, no point of a body moves more than sum_i |dq_i| * R[i] where R[i] bounds the distance
of the body's points from joint i's axis over every posture. R comes from the chain's
geometry (the frames at zero angles), not from sampling postures, so it is a true bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.kinematics import ArmKinematics


@dataclass(frozen=True)
class ChainGeometry:
    """The chain at zero angles: `offsets[k]` is frame k+1's origin in frame k (frame 0
    = base, frame k = the child link of joint k), `offsets[n]` the TCP's in frame n;
    `axes[i]` joint i+1's unit axis in frame i+1; `tcp_in_last` the TCP's 4x4 in frame n."""

    offsets: np.ndarray
    axes: np.ndarray
    tcp_in_last: np.ndarray

    @classmethod
    def of(cls, kinematics: ArmKinematics) -> ChainGeometry:
        n = kinematics.n
        zero = np.zeros(n)
        frames = kinematics.frames_3x4(zero)
        rotations, origins = frames[:, :, :3], frames[:, :, 3]
        offsets = np.einsum("kji,kj->ki", rotations[:-1], origins[1:] - origins[:-1])
        world_axes = kinematics.jacobian(zero)[3:].T  # (n, 3), base frame
        axes = np.einsum("kji,kj->ki", rotations[1 : n + 1], world_axes)
        last = np.eye(4)
        last[:3] = frames[n]
        tcp = np.eye(4)
        tcp[:3] = frames[n + 1]
        return cls(offsets, axes, np.linalg.inv(last) @ tcp)


def _axis_distance(points: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Distance of points (k, 3) from the line through the origin along the unit axis."""
    return np.linalg.norm(points - np.outer(points @ axis, axis), axis=-1)


def sweep_radii(
    chain: ChainGeometry, frame: int, centres: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """R (n,) for a body on `frame` covered by spheres (centres in that frame, every jaw
    travel it can take among them): zero for the joints after the frame.

    For the joint whose child is the frame, the body is rigid in the joint's frame: the
    exact largest axis distance of the spheres. For a joint further up, the body's points
    are at most |the next joint's origin off this axis| + the lengths of the links in
    between + the body's reach from its own frame (triangle inequality; lengths survive
    every rotation)."""
    n = len(chain.axes)
    reach = float(np.max(np.linalg.norm(centres, axis=1) + radii))
    radius = np.zeros(n)
    for i in range(min(frame, n)):
        if frame == i + 1:
            radius[i] = float(np.max(_axis_distance(centres, chain.axes[i]) + radii))
        else:
            head = float(_axis_distance(chain.offsets[i + 1][None], chain.axes[i])[0])
            links = float(np.linalg.norm(chain.offsets[i + 2 : frame], axis=1).sum())
            radius[i] = head + links + reach
    return radius
