"""The arm's solids: the URDF's collisions placed on the kinematic chain's frames.

Each body rides on one frame of the chain (frame 0: the base; frame k: the child link of
arm joint k, 1..n). Between that frame and the body there are only fixed joints and the
jaw's slides (the fingers), so a body's placement in its frame is a fixed rotation and an
offset that moves linearly with the jaw travel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import coal
import numpy as np

from backend.kinematics import ArmKinematics
from protocol.urdf import Collision, Joint, Robot, origin_matrix

from . import solids

BASE_FRAME = 0


@dataclass(frozen=True, eq=False)
class ArmBody:
    """One solid riding on the arm (or held by it).

    `frame`: the chain frame it rides on; `rotation`, `offset`: the body's pose in that
    frame with the jaw closed; `jaw_direction`: how far the offset moves per metre of jaw
    travel (zero but for the fingers); `link`: the URDF link (or a held body's name).
    """

    name: str
    link: str
    shape: str
    size: tuple[float, ...]
    frame: int
    rotation: np.ndarray
    offset: np.ndarray
    jaw_direction: np.ndarray
    geometry: coal.CollisionGeometry

    def pose_in_frame(self, jaw_m: float) -> np.ndarray:
        """4x4 pose of the body in its frame at a jaw travel (m)."""
        pose = np.eye(4)
        pose[:3, :3] = self.rotation
        pose[:3, 3] = self.offset + jaw_m * self.jaw_direction
        return pose


def chain_links(robot: Robot, kinematics: ArmKinematics) -> list[str]:
    """The link each chain frame is: the base, then each arm joint's child link."""
    return [kinematics_base(robot, kinematics)] + [robot.joint(n).child for n in kinematics.names]


def kinematics_base(robot: Robot, kinematics: ArmKinematics) -> str:
    return robot.joint(kinematics.names[0]).parent


def jaw_joint(robot: Robot) -> Joint | None:
    """The actuated prismatic joint (the jaw), if the robot has one."""
    return next((j for j in robot.joints if j.type == "prismatic" and j.mimic is None), None)


def _placement(
    robot: Robot, frames: dict[str, int], link: str
) -> tuple[int, np.ndarray, np.ndarray]:
    """(frame, 4x4 of the link in that frame with the jaw closed, jaw direction there)."""
    by_child = {j.child: j for j in robot.joints}
    jaw = jaw_joint(robot)
    below: list[Joint] = []
    while link not in frames:
        joint = by_child.get(link)
        if joint is None:
            raise ValueError(f"link {link!r} does not hang on the arm's chain")
        driver = joint.mimic or joint.name  # a mimic joint follows its master
        if joint.type == "prismatic" and (jaw is None or driver != jaw.name):
            raise ValueError(f"link {link!r}: prismatic joint {joint.name!r} is not the jaw")
        if joint.type not in ("fixed", "prismatic"):
            raise ValueError(f"link {link!r}: joint {joint.name!r} is not on the arm's chain")
        below.append(joint)
        link = joint.parent
    pose, direction = np.eye(4), np.zeros(3)
    for joint in reversed(below):
        pose = pose @ origin_matrix(joint.origin)
        if joint.type == "prismatic":
            axis = np.asarray(joint.axis, dtype=float) / np.linalg.norm(joint.axis)
            factor = joint.mimic_multiplier if joint.mimic else 1.0
            direction = direction + pose[:3, :3] @ (factor * axis)
    return frames[link], pose, direction


def _body_names(collisions: Sequence[Collision]) -> list[str]:
    """A link's one collision is named after the link; several get '#k' suffixes."""
    counts: dict[str, int] = {}
    for collision in collisions:
        counts[collision.link] = counts.get(collision.link, 0) + 1
    seen: dict[str, int] = {}
    names = []
    for collision in collisions:
        k = seen.get(collision.link, 0)
        seen[collision.link] = k + 1
        names.append(collision.link if counts[collision.link] == 1 else f"{collision.link}#{k}")
    return names


def arm_bodies(robot: Robot, kinematics: ArmKinematics) -> list[ArmBody]:
    """Every URDF collision as a body on the chain, in the URDF's order."""
    frames = {link: k for k, link in enumerate(chain_links(robot, kinematics))}
    bodies = []
    for name, collision in zip(_body_names(robot.collisions), robot.collisions, strict=True):
        frame, link_pose, direction = _placement(robot, frames, collision.link)
        size = solids.check_size(collision.shape, collision.size, f"collision of {name!r}")
        pose = link_pose @ origin_matrix(collision.origin)
        bodies.append(
            ArmBody(
                name,
                collision.link,
                collision.shape,
                size,
                frame,
                pose[:3, :3].copy(),
                pose[:3, 3].copy(),
                direction,
                solids.geometry(collision.shape, size),
            )
        )
    return bodies


def adjacent_pairs(robot: Robot, bodies: Sequence[ArmBody]) -> set[frozenset[str]]:
    """Pairs of bodies that touch by construction where a joint joins them: each body
    with the body of its nearest ancestor link that has one, and bodies of the same link.
    A joint's two links meet at the joint; their distance says nothing about danger."""
    parent_link = {j.child: j.parent for j in robot.joints}
    by_link: dict[str, list[str]] = {}
    for body in bodies:
        by_link.setdefault(body.link, []).append(body.name)
    pairs: set[frozenset[str]] = set()
    for link, names in by_link.items():
        pairs |= {frozenset((a, b)) for a in names for b in names if a != b}
        ancestor = parent_link.get(link)
        while ancestor is not None and ancestor not in by_link:
            ancestor = parent_link.get(ancestor)
        if ancestor is not None:
            pairs |= {frozenset((a, b)) for a in names for b in by_link[ancestor]}
    return pairs
