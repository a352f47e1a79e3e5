"""A small reader for `uw3.urdf`: joints with limits, and links with visual and collision
geometry.

Only what the rig uses is read (joint origins, axes, limits, mimics; box and cylinder
visuals; box, cylinder and sphere collisions). Angles in radians, lengths in metres.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from . import URDF_PATH


def _floats(text: str | None, default: str) -> tuple[float, ...]:
    return tuple(float(v) for v in (text or default).split())


@dataclass(frozen=True)
class Origin:
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def parse(cls, element: ET.Element | None) -> Origin:
        if element is None:
            return cls()
        return cls(_floats(element.get("xyz"), "0 0 0"), _floats(element.get("rpy"), "0 0 0"))


@dataclass(frozen=True)
class Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: Origin
    axis: tuple[float, float, float]
    lower: float
    upper: float
    velocity: float
    mimic: str | None = None
    mimic_multiplier: float = 1.0

    @property
    def continuous(self) -> bool:
        return self.type == "continuous"

    @property
    def actuated(self) -> bool:
        return self.type in ("revolute", "continuous", "prismatic") and self.mimic is None


@dataclass(frozen=True)
class Visual:
    link: str
    origin: Origin
    shape: str
    """"box" (size = x, y, z) or "cylinder" (size = radius, length along local z)."""
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Collision:
    """A link's collision solid: what must stay clear, slightly larger than its visual."""

    link: str
    origin: Origin
    shape: str
    """"box" (size = x, y, z), "cylinder" (size = radius, length along local z) or
    "sphere" (size = (radius,))."""
    size: tuple[float, ...]


@dataclass(frozen=True)
class Robot:
    name: str
    joints: tuple[Joint, ...]
    visuals: tuple[Visual, ...]
    collisions: tuple[Collision, ...] = ()

    def joint(self, name: str) -> Joint:
        for joint in self.joints:
            if joint.name == name:
                return joint
        raise KeyError(f"no joint {name!r} in {self.name}")

    @property
    def arm_joints(self) -> tuple[Joint, ...]:
        """The six revolute/continuous arm joints, base to wrist."""
        return tuple(j for j in self.joints if j.type in ("revolute", "continuous"))


def _joint(element: ET.Element) -> Joint:
    kind = element.get("type", "fixed")
    limit = element.find("limit")
    lower, upper = (-math.inf, math.inf) if kind == "continuous" else (0.0, 0.0)
    velocity = math.inf
    if limit is not None:
        if kind != "continuous":
            lower = float(limit.get("lower", "0"))
            upper = float(limit.get("upper", "0"))
        velocity = float(limit.get("velocity", "inf"))
    axis = element.find("axis")
    mimic = element.find("mimic")
    return Joint(
        name=element.get("name", ""),
        type=kind,
        parent=element.find("parent").get("link"),
        child=element.find("child").get("link"),
        origin=Origin.parse(element.find("origin")),
        axis=_floats(None if axis is None else axis.get("xyz"), "1 0 0"),
        lower=lower,
        upper=upper,
        velocity=velocity,
        mimic=None if mimic is None else mimic.get("joint"),
        mimic_multiplier=1.0 if mimic is None else float(mimic.get("multiplier", "1")),
    )


def _shape(geometry: ET.Element | None, kinds: tuple[str, ...]) -> tuple[str, tuple] | None:
    """(shape, size) of the first solid of these kinds in a <geometry>; None if none."""
    for shape in geometry if geometry is not None else ():
        if shape.tag not in kinds:
            continue
        if shape.tag == "box":
            return "box", _floats(shape.get("size"), "0 0 0")
        if shape.tag == "cylinder":
            return "cylinder", (float(shape.get("radius")), float(shape.get("length")))
        return "sphere", (float(shape.get("radius")),)
    return None


def _visuals(root: ET.Element) -> list[Visual]:
    colours = {
        m.get("name"): _floats(m.find("color").get("rgba"), "0.5 0.5 0.5 1")
        for m in root.findall("material")
        if m.find("color") is not None
    }
    visuals = []
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            solid = _shape(visual.find("geometry"), ("box", "cylinder"))
            if solid is None:
                continue
            material = visual.find("material")
            rgba = colours.get(material.get("name") if material is not None else None)
            visuals.append(
                Visual(
                    link.get("name"),
                    Origin.parse(visual.find("origin")),
                    *solid,
                    rgba or (0.5, 0.5, 0.5, 1.0),
                )
            )
    return visuals


def _collisions(root: ET.Element) -> list[Collision]:
    collisions = []
    for link in root.findall("link"):
        for collision in link.findall("collision"):
            solid = _shape(collision.find("geometry"), ("box", "cylinder", "sphere"))
            if solid is not None:
                origin = Origin.parse(collision.find("origin"))
                collisions.append(Collision(link.get("name"), origin, *solid))
    return collisions


@cache
def load_robot(path: Path = URDF_PATH) -> Robot:
    root = ET.parse(path).getroot()
    joints = tuple(_joint(j) for j in root.findall("joint"))
    return Robot(root.get("name", ""), joints, tuple(_visuals(root)), tuple(_collisions(root)))


def origin_matrix(origin: Origin) -> np.ndarray:
    """4x4 transform of a URDF origin (xyz, then fixed-axis roll-pitch-yaw)."""
    roll, pitch, yaw = origin.rpy
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    transform = np.eye(4)
    transform[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    transform[:3, 3] = origin.xyz
    return transform


def joint_motion(joint: Joint, value: float) -> np.ndarray:
    """4x4 motion of a joint at ``value`` (rad or m) about / along its axis."""
    transform = np.eye(4)
    axis = np.asarray(joint.axis, float) / np.linalg.norm(joint.axis)
    if joint.type in ("revolute", "continuous"):
        x, y, z = axis
        c, s = math.cos(value), math.sin(value)
        k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
        transform[:3, :3] = np.eye(3) + s * k + (1 - c) * (k @ k)
    elif joint.type == "prismatic":
        transform[:3, 3] = axis * value
    return transform


def link_poses(robot: Robot, positions: dict[str, float]) -> dict[str, np.ndarray]:
    """Every link's 4x4 pose in the root link's frame for the given joint positions
    (missing joints at 0; mimic joints follow their master). For drawing and for the
    world model, not for the control cycle."""
    children = {j.child: j for j in robot.joints}
    poses: dict[str, np.ndarray] = {}

    def pose_of(link: str) -> np.ndarray:
        if link not in poses:
            joint = children.get(link)
            if joint is None:
                poses[link] = np.eye(4)
            else:
                value = positions.get(joint.mimic or joint.name, 0.0)
                if joint.mimic is not None:
                    value *= joint.mimic_multiplier
                poses[link] = (
                    pose_of(joint.parent) @ origin_matrix(joint.origin) @ joint_motion(joint, value)
                )
        return poses[link]

    for joint in robot.joints:
        pose_of(joint.child)
    return poses
