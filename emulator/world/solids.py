"""The world's solids as collision shapes, and the arm's links they ride on.

Every solid is one `Primitive` as the world draws it (`meshes.py`): the arm's URDF visuals
on their links, the tool's parts, the ROV's boxes, the bucket's floor and walls, the
cable's segments; the seabed becomes a half-space (everything below the drawn sheet is
solid, so nothing can pass under it). `contact.py` decides what touches what on these.

`ArmChain` gives every link's pose in one pass over the URDF tree, each arm joint's axis
in the base frame (how a joint's turn moves a point on a link), and, per link, a bound on
how far any point within a given reach of the link's origin moves when the joints turn:
turning joint i by ``a`` moves a point along an arc of at most ``a`` times its distance
from joint i's axis, which is at most the chain's length from joint i to the link plus
the point's reach, whatever the other joints do (`LinkPose.shift_bound_m`'s idea). For
the joint nearest the link (nothing but slides between) the distance from its axis is
known from the solid's corners: a wrist rolling a long tool about its length moves it
little.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import coal
import numpy as np

from protocol.urdf import Joint, Robot, joint_motion, origin_matrix

from . import geometry as geo
from .config import SceneConfig

Carrier = Literal["arm", "tool", "scene"]
HALFSPACE_NORMAL = np.array([0.0, 0.0, 1.0])  # a plane primitive's normal: its local z


@dataclass(frozen=True, eq=False)
class Solid:
    """One solid. ``carrier``: what moves it: an arm link (``link``), the tool, or
    nothing (the scene). ``local``: its pose in the link's frame (arm), in the tool frame
    at the tool's current opening (tool; kept by the contact monitor), or in the base
    frame (scene). ``reach_m``: the farthest any of its points lies from its link's origin
    (arm) or from the tool frame's origin (tool), at any finger travel; 0 for the scene."""

    name: str
    carrier: Carrier
    shape: coal.ShapeBase
    local: np.ndarray
    reach_m: float
    link: str | None = None
    corners: np.ndarray | None = None
    """The corners of its bounding box in its link's or the tool's frame (arm, tool)."""


def shape_of(primitive: geo.Primitive) -> coal.ShapeBase:
    """The coal shape of a primitive, in the primitive's own frame (centred on it)."""
    if primitive.shape == "box":
        return coal.Box(*primitive.size)  # coal takes the full edge lengths
    if primitive.shape == "cylinder":
        radius, length = primitive.size
        return coal.Cylinder(radius, abs(length))
    return coal.Halfspace(HALFSPACE_NORMAL, 0.0)


def reach_of(primitive: geo.Primitive, origin: np.ndarray) -> float:
    """The farthest point of a (finite) primitive from ``origin`` (same frame), m: its
    bounding box's farthest corner, which lies no nearer than any point of the solid."""
    return float(np.linalg.norm(primitive.corners() - origin, axis=1).max())


def scene_solids(scene: SceneConfig) -> list[Solid]:
    """The solids that never move: the ROV's boxes, the bucket, the seabed, the cable."""
    rov = [(f"rov_{p.name}", p) for p in geo.rov_parts(scene)]
    rest = [
        *geo.bucket_parts(scene.bucket),
        geo.seabed_part(scene),
        *geo.cable_parts(scene.cable),
    ]
    return [
        Solid(name, "scene", shape_of(p), np.array(p.pose), 0.0)
        for name, p in [*rov, *((p.name, p) for p in rest)]
    ]


def tool_solids(scene: SceneConfig) -> list[Solid]:
    """The tool's parts; ``local`` at the open tool (the monitor moves the fingers), the
    corners and reach those of the part open and closed."""
    solids = []
    origin = np.zeros(3)
    closed = {p.name: p for p in geo.tool_parts(scene.tool, np.eye(4), 0.0)}
    for part in geo.tool_parts(scene.tool, np.eye(4), 1.0):
        reach = max(reach_of(part, origin), reach_of(closed[part.name], origin))
        corners = np.vstack([part.corners(), closed[part.name].corners()])
        shape = shape_of(part)
        solids.append(Solid(part.name, "tool", shape, np.array(part.pose), reach, None, corners))
    return solids


def tool_local_poses(scene: SceneConfig, opening: float) -> dict[str, np.ndarray]:
    """Each tool part's pose in the tool frame at ``opening`` (0 closed .. 1 open)."""
    return {p.name: p.pose for p in geo.tool_parts(scene.tool, np.eye(4), opening)}


class ArmChain:
    """The arm's links along the URDF tree: their poses, the arm joints' axes, and the
    bound on how far a point on a link moves (see the module docstring). Inputs are the
    arm joint angles (rad) and the finger travel (m), in `ArmChain.inputs` order."""

    def __init__(self, robot: Robot) -> None:
        self.arm = [j.name for j in robot.arm_joints]
        self.inputs = [*self.arm, "jaw"]
        self.root = _root(robot)
        self.joints = _in_tree_order(robot, self.root)
        self.links = [self.root, *(j.child for j in self.joints)]
        self._parent = {j.child: j.parent for j in self.joints}
        self._by_child = {j.child: j for j in self.joints}
        self._origins = np.array([origin_matrix(j.origin) for j in self.joints])
        terms = [geo.motion_terms(j) for j in self.joints]
        self._first = np.array([o @ t[0] for o, t in zip(self._origins, terms, strict=True)])
        self._second = np.array([o @ t[1] for o, t in zip(self._origins, terms, strict=True)])
        self._drives = [geo.joint_source(j, self.inputs) for j in self.joints]
        self._local_axes = {
            j.name: np.asarray(j.axis, float) / np.linalg.norm(j.axis) for j in robot.arm_joints
        }
        self._arm_children = [robot.joint(name).child for name in self.arm]

    def frames(self, joint_positions: Sequence[float], jaw_m: float) -> dict[str, np.ndarray]:
        """Every link's 4x4 pose in the root (base) frame."""
        values = [*(float(v) for v in joint_positions), float(jaw_m)]
        steps = geo.joint_steps(self._drives, values, self._origins, self._first, self._second)
        poses = {self.root: np.eye(4)}
        for joint, step in zip(self.joints, steps, strict=True):
            poses[joint.child] = poses[joint.parent] @ step
        return poses

    def joint_axes(self, frames: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(unit axes, points on them), (n_arm, 3) each, base frame: each arm joint turns
        its child link about its axis through the child link's origin."""
        axes, points = [], []
        for name, child in zip(self.arm, self._arm_children, strict=True):
            pose = frames[child]
            axes.append(pose[:3, :3] @ self._local_axes[name])
            points.append(pose[:3, 3])
        return np.array(axes), np.array(points)

    def ancestors(self, link: str) -> list[Joint]:
        """The joints from the root down to ``link``, root first."""
        chain = []
        while link in self._by_child:
            chain.append(self._by_child[link])
            link = self._parent[link]
        return chain[::-1]

    def moved_by(self, link: str) -> np.ndarray:
        """Per arm joint: whether it moves ``link`` (bool, n_arm)."""
        names = {j.mimic or j.name for j in self.ancestors(link)}
        return np.array([name in names for name in self.arm])

    def sweep_radii(
        self, link: str, reach_m: float, corners: np.ndarray | None = None
    ) -> np.ndarray:
        """Per input (arm joints, then the finger travel): how far, at most, a point within
        ``reach_m`` of ``link``'s origin moves per unit of that input (m/rad, m/m). With
        ``corners`` (points in the link's frame whose convex hull holds the solid), the
        joint nearest the link counts their farthest distance from its axis instead."""
        radii = np.zeros(len(self.inputs))
        chain = self.ancestors(link)
        for k, joint in enumerate(chain):
            index, factor, revolute = geo.joint_source(joint, self.inputs)
            if index is None:
                continue
            if not revolute:
                radii[index] += abs(factor)  # a slide moves every point by its travel
                continue
            below = chain[k + 1 :]
            radius = sum(_offset_bound_m(j) for j in below) + reach_m
            if corners is not None and all(j.type in ("fixed", "prismatic") for j in below):
                radius = min(radius, _axis_distance_m(joint, below, corners))
            radii[index] += abs(factor) * radius
        return radii


def _axis_distance_m(joint: Joint, below: list[Joint], corners: np.ndarray) -> float:
    """The farthest of the corners from ``joint``'s axis (through its child's origin),
    the slides ``below`` it anywhere in their travel (the farthest lies at an extreme)."""
    travels = [(j.lower, j.upper) if j.type == "prismatic" else (0.0,) for j in below]
    axis = np.asarray(joint.axis, float) / np.linalg.norm(joint.axis)
    farthest = 0.0
    for values in itertools.product(*travels):
        to_child = np.eye(4)
        for j, value in zip(below, values, strict=True):
            to_child = to_child @ origin_matrix(j.origin) @ joint_motion(j, value)
        points = geo.transform_points(to_child, corners)
        radial = points - np.outer(points @ axis, axis)
        farthest = max(farthest, float(np.linalg.norm(radial, axis=1).max()))
    return farthest


def _root(robot: Robot) -> str:
    children = {j.child for j in robot.joints}
    roots = {j.parent for j in robot.joints} - children
    if len(roots) != 1:
        raise ValueError(f"{robot.name}: expected one root link, got {sorted(roots)}")
    return roots.pop()


def _in_tree_order(robot: Robot, root: str) -> list[Joint]:
    """The joints ordered so that every joint comes after the one that carries its parent."""
    placed, ordered = {root}, []
    pending = list(robot.joints)
    while pending:
        ready = [j for j in pending if j.parent in placed]
        if not ready:
            raise ValueError(f"{robot.name}: joints not connected to {root}")
        for joint in ready:
            ordered.append(joint)
            placed.add(joint.child)
            pending.remove(joint)
    return ordered


def _offset_bound_m(joint: Joint) -> float:
    """How far a joint's child origin lies from its parent's, at most, m."""
    travel = max(abs(joint.lower), abs(joint.upper)) if joint.type == "prismatic" else 0.0
    return math.hypot(*joint.origin.xyz) + travel


def arm_solids(robot: Robot) -> list[Solid]:
    """The URDF's visuals on their links, named by link (and index where a link has more)."""
    counts: dict[str, int] = {}
    for visual in robot.visuals:
        counts[visual.link] = counts.get(visual.link, 0) + 1
    solids, seen = [], dict.fromkeys(counts, 0)
    for visual in robot.visuals:
        local = origin_matrix(visual.origin)
        primitive = geo.Primitive(visual.shape, visual.size, local, visual.rgba[:3], visual.link)
        name = visual.link if counts[visual.link] == 1 else f"{visual.link}_{seen[visual.link]}"
        seen[visual.link] += 1
        reach = reach_of(primitive, np.zeros(3))
        corners = primitive.corners()
        solids.append(Solid(name, "arm", shape_of(primitive), local, reach, visual.link, corners))
    return solids
