"""An independent FK oracle: the URDF chain rebuilt with scipy rotations and 4x4 products.

It shares nothing with backend.kinematics but the parsed URDF: rotations come from
scipy (`from_euler` for origins, `from_rotvec` per joint), the chain is walked by name.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from protocol.urdf import Joint, Robot


def transform(rotation: Rotation, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation.as_matrix()
    T[:3, 3] = translation
    return T


def chain(robot: Robot, tip: str = "tcp", base: str = "base_link") -> list[Joint]:
    by_child = {j.child: j for j in robot.joints}
    joints = []
    link = tip
    while link != base:
        joints.append(by_child[link])
        link = joints[-1].parent
    return joints[::-1]


def reference_frames(robot: Robot, q, tip: str = "tcp") -> list[np.ndarray]:
    """4x4 frames of every movable joint's child link, then the tip, base frame."""
    T = np.eye(4)
    frames = []
    angles = iter(q)
    for joint in chain(robot, tip):
        # URDF rpy: fixed-axis roll, pitch, yaw = scipy's extrinsic "xyz".
        T = T @ transform(Rotation.from_euler("xyz", joint.origin.rpy), joint.origin.xyz)
        if joint.type in ("revolute", "continuous"):
            axis = np.asarray(joint.axis, dtype=float)
            angle = next(angles)
            T = T @ transform(Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle), [0, 0, 0])
            frames.append(T)
    return [*frames, T]


def reference_fk(robot: Robot, q, tip: str = "tcp") -> np.ndarray:
    return reference_frames(robot, q, tip)[-1]
