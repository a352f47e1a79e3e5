"""Geometry of the emulated world: poses, drawable primitives, the tool's parts, the cable.

Frames (metres, radians):

- base: the arm base, x forward out of the ROV front, y left, z up;
- bucket: origin at the centre of the inner floor (the floor's top face), z out of the
  opening; the inner cavity is ``|x| <= inner_x/2, |y| <= inner_y/2, 0 <= z <= depth``;
- tool: origin at the handle's centre, z along the body from the tool's jaws up to the
  handle, the handle bar along ``tool.handle.axis``. The tool's jaws sit at the lower end;
  their grip centre is at ``(0, 0, -length)`` and their two fingers move along the handle's
  axis. ``length`` is T_tool of paper eq. 5.

Everything here is plain geometry; the rules of grasping live in `grasp.py`.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from protocol.site import (
    Solid,
    bucket_solids,
    rov_solids,
    seabed_solid,
    tool_rest_pose,
)
from protocol.urdf import Joint, Robot, link_poses, origin_matrix

if TYPE_CHECKING:
    from .config import BucketConfig, CableConfig, SceneConfig, ToolConfig

Shape = Literal["box", "cylinder", "plane"]

YOKE_THICKNESS_M = 0.02  # the cross piece the tool's fingers slide on
VERTEX_EPS_M = 1e-6  # a cable point this close to a polyline vertex is on it

TOOL_BODY_RGB = (0.28, 0.29, 0.31)
TOOL_HANDLE_RGB = (1.0, 0.5, 0.05)
TOOL_FINGER_RGB = (0.75, 0.12, 0.10)
CABLE_RGB = (0.07, 0.07, 0.09)
SEABED_RGB = (0.76, 0.70, 0.52)


@dataclass(frozen=True, eq=False)
class Primitive:
    """One drawable solid. ``size``: box (x, y, z) m; cylinder (radius, length along its
    local z) m; plane (x, y extent) m, normal = local z. ``pose``: 4x4 in the base frame
    (read-only copy), centred on the solid. ``rgb``: 0..1."""

    shape: Shape
    size: tuple[float, ...]
    pose: np.ndarray
    rgb: tuple[float, float, float]
    name: str

    def __post_init__(self) -> None:
        pose = np.array(self.pose, dtype=float)
        if pose.shape != (4, 4):
            raise ValueError(f"primitive {self.name!r}: pose must be 4x4, got {pose.shape}")
        pose.flags.writeable = False
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "size", tuple(float(s) for s in self.size))
        object.__setattr__(self, "rgb", tuple(float(c) for c in self.rgb))

    def corners(self) -> np.ndarray:
        """Corners of the solid's local bounding box in the base frame, (n, 3) m."""
        if self.shape == "box":
            half = np.array(self.size) / 2
        elif self.shape == "cylinder":
            radius, length = self.size
            half = np.array([radius, radius, length / 2])
        else:
            half = np.array([self.size[0] / 2, self.size[1] / 2, 0.0])
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return transform_points(self.pose, signs * half)


def translation(xyz: np.ndarray | list[float]) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, 3] = xyz
    return transform


def frame(origin: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """4x4 with the given origin, x axis and z axis (z made orthogonal to x), y = z x x."""
    x = np.asarray(x, float) / np.linalg.norm(x)
    z = np.asarray(z, float) - (np.dot(z, x)) * x
    z /= np.linalg.norm(z)
    transform = np.eye(4)
    transform[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    transform[:3, 3] = origin
    return transform


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    points = np.atleast_2d(np.asarray(points, float))
    return points @ pose[:3, :3].T + pose[:3, 3]


def unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, float) / np.linalg.norm(v)


def aabb(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min corner, max corner) of points (n, 3), m."""
    points = np.atleast_2d(points)
    return points.min(axis=0), points.max(axis=0)


def arm_link_frames(
    robot: Robot, joint_positions: Sequence[float], jaw_m: float
) -> dict[str, np.ndarray]:
    """Every link's 4x4 pose for the arm joint angles (rad, base to wrist) and each
    finger's travel ``jaw_m`` (m; the jaw opening is twice it)."""
    names = [j.name for j in robot.arm_joints]
    positions = dict(zip(names, (float(q) for q in joint_positions), strict=True))
    return link_poses(robot, {**positions, "jaw": float(jaw_m)})


class LinkPose:
    """One link's 4x4 pose in the root frame, along its chain only: what the world's
    100 Hz step needs (the TCP), without every other link's pose that `arm_link_frames`
    computes. Each joint's ``origin @ motion(value)`` is linear in two coefficients
    (Rodrigues: sin, 1 - cos; prismatic: the travel), so all of them come out of three
    array operations on matrices made once, then one product along the chain."""

    def __init__(self, robot: Robot, link: str) -> None:
        children = {j.child: j for j in robot.joints}
        chain: list[Joint] = []
        while link in children:
            chain.append(children[link])
            link = children[link].parent
        self._names = [j.name for j in robot.arm_joints]
        origins, terms, self._joints = [], [], []
        for joint in reversed(chain):
            origin = origin_matrix(joint.origin)
            if joint.type == "fixed" and origins:  # fold fixed joints into the one before
                origins[-1] = origins[-1] @ origin
                terms[-1] = (terms[-1][0] @ origin, terms[-1][1] @ origin)
                continue
            k1, k2 = motion_terms(joint)
            origins.append(origin)
            terms.append((origin @ k1, origin @ k2))
            self._joints.append(None if joint.type == "fixed" else joint)
        self._origins = np.array(origins)
        self._first = np.array([t[0] for t in terms])
        self._second = np.array([t[1] for t in terms])
        inputs = [*self._names, "jaw"]
        self._sources = [joint_source(j, inputs) for j in self._joints]
        """Per chain joint: which input drives it (None: none), the factor, revolute?"""
        self._length_m = sum(math.hypot(*joint.origin.xyz) for joint in chain)
        arm = range(len(self._names))
        self._turns = [(i, factor) for i, factor, _ in self._sources if i is not None]
        self._turns_with_arm_only = all(
            i is None or (i in arm and revolute) for i, _, revolute in self._sources
        )

    def shift_bound_m(self, before: Sequence[float], after: Sequence[float]) -> float:
        """At most how far (m) the link's origin is from where it was when the arm
        joint angles (rad) go from ``before`` to ``after``, whatever the finger travel.
        Turned one joint at a time, a turn by ``a`` moves the origin along an arc of at
        most ``a`` times its distance from that joint, and no distance along the chain
        exceeds the chain's length; infinite where a slide or the fingers move the link."""
        if not self._turns_with_arm_only:
            return math.inf
        return self._length_m * sum(abs(f * (after[i] - before[i])) for i, f in self._turns)

    def __call__(self, joint_positions: Sequence[float], jaw_m: float) -> np.ndarray:
        """The pose for the arm joint angles (rad) and the finger travel (m)."""
        inputs = np.asarray(joint_positions, dtype=float).tolist()
        if len(inputs) != len(self._names):
            raise ValueError(f"{len(self._names)} joint positions expected, got {len(inputs)}")
        inputs.append(float(jaw_m))
        steps = joint_steps(self._sources, inputs, self._origins, self._first, self._second)
        pose = steps[0]
        for step in steps[1:]:
            pose = pose @ step
        return pose


def joint_source(joint: Joint | None, inputs: list[str]) -> tuple[int | None, float, bool]:
    """(the index in ``inputs`` of what drives ``joint``, its factor, whether it turns):
    a mimic joint follows the joint it mimics, times its multiplier; a fixed joint or one
    no input names stays at 0."""
    if joint is None:
        return None, 0.0, False
    name = joint.mimic or joint.name
    factor = joint.mimic_multiplier if joint.mimic is not None else 1.0
    index = inputs.index(name) if name in inputs else None
    return index, factor, joint.type != "prismatic"


def motion_terms(joint: Joint) -> tuple[np.ndarray, np.ndarray]:
    """The 4x4 matrices that `joint_motion` is identity + a * first + b * second of."""
    first, second = np.zeros((4, 4)), np.zeros((4, 4))
    if joint.type == "fixed":
        return first, second
    x, y, z = np.asarray(joint.axis, float) / np.linalg.norm(joint.axis)
    if joint.type == "prismatic":
        first[:3, 3] = x, y, z
        return first, second
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    first[:3, :3], second[:3, :3] = k, k @ k
    return first, second


# -- the tool -------------------------------------------------------------------------------
def joint_steps(
    sources: Sequence[tuple[int | None, float, bool]],
    inputs: Sequence[float],
    origins: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
) -> np.ndarray:
    """Each joint's 4x4 step (origin times its motion) for the ``inputs`` (joint angles,
    then the finger travel): R = I + sin(a) K + (1 - cos(a)) K^2 folded into ``first``
    and ``second`` (`motion_terms`), a slide as its travel times ``first``."""
    # A handful of joints: Python's math beats NumPy's per-call cost here.
    coefficients = []
    for index, factor, revolute in sources:
        value = 0.0 if index is None else inputs[index] * factor
        if revolute:
            coefficients.append((math.sin(value), 1.0 - math.cos(value)))
        else:
            coefficients.append((value, 0.0))
    k = np.array(coefficients)[:, :, None, None]
    return origins + k[:, 0] * first + k[:, 1] * second


def tool_length_m(tool: ToolConfig) -> float:
    return tool.length_mm / 1000.0


def tool_gap_m(tool: ToolConfig, opening: float) -> float:
    """Gap between the tool's fingers at ``opening`` (0 closed .. 1 open), m."""
    jaws = tool.jaws
    fraction = min(1.0, max(0.0, opening))
    return (jaws.closed_gap_mm + fraction * (jaws.open_gap_mm - jaws.closed_gap_mm)) / 1000.0


def handle_direction(tool: ToolConfig) -> np.ndarray:
    """The handle's unit axis in the tool frame (``tool.handle.axis`` in the x-y plane)."""
    return np.array(_handle_direction(tuple(tool.handle.axis)))


@functools.lru_cache(maxsize=16)
def _handle_direction(axis: tuple[float, ...]) -> tuple[float, float, float]:
    """`handle_direction` by value: the world's 100 Hz step asks for it every time."""
    x, y = axis[0], axis[1]
    return tuple(unit([x, y, 0.0]).tolist())


def tool_jaw_axes(tool: ToolConfig) -> np.ndarray:
    """3x3, columns in the tool frame: t (finger travel = handle axis), w = z x t, z."""
    t = handle_direction(tool)
    z = np.array([0.0, 0.0, 1.0])
    return np.column_stack([t, np.cross(z, t), z])


def initial_tool_pose(scene: SceneConfig) -> np.ndarray:
    """The tool's initial pose: where the site has it rest (`protocol.site.tool_rest_pose`)."""
    return tool_rest_pose(scene)


def handle_axis(tool: ToolConfig, tool_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre m, unit axis) of the handle bar in the base frame."""
    return tool_pose[:3, 3].copy(), tool_pose[:3, :3] @ handle_direction(tool)


def tool_grip(tool: ToolConfig, tool_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(grip centre m, unit finger-travel axis) of the tool's jaws in the base frame."""
    centre = transform_points(tool_pose, [0.0, 0.0, -tool_length_m(tool)])[0]
    return centre, tool_pose[:3, :3] @ handle_direction(tool)


def tool_parts(tool: ToolConfig, tool_pose: np.ndarray, opening: float) -> list[Primitive]:
    """Body, handle bar, yoke and the two fingers (at ``opening``, 0..1), base frame."""
    jaws = tool.jaws
    axes = np.eye(4)
    axes[:3, :3] = tool_jaw_axes(tool)
    t, w, z = axes[:3, 0], axes[:3, 1], axes[:3, 2]
    finger_bottom = -(tool_length_m(tool) + jaws.tip_beyond_m)
    finger_top = finger_bottom + jaws.finger_length_m
    yoke_top = finger_top + YOKE_THICKNESS_M
    body = frame(z * yoke_top / 2, w, z)
    handle = frame(np.zeros(3), w, t)
    yoke = axes @ translation([0.0, 0.0, finger_top + YOKE_THICKNESS_M / 2])
    span = jaws.open_gap_mm / 1000.0 + 2 * jaws.finger_thickness_m
    parts = [
        Primitive("cylinder", (tool.body_radius_m, -yoke_top), body, TOOL_BODY_RGB, "tool_body"),
        Primitive(
            "cylinder",
            (tool.handle.radius_m, tool.handle.length_m),
            handle,
            TOOL_HANDLE_RGB,
            "tool_handle",
        ),
        Primitive(
            "box", (span, jaws.finger_width_m, YOKE_THICKNESS_M), yoke, TOOL_BODY_RGB, "tool_yoke"
        ),
    ]
    offset = tool_gap_m(tool, opening) / 2 + jaws.finger_thickness_m / 2
    size = (jaws.finger_thickness_m, jaws.finger_width_m, jaws.finger_length_m)
    for side, sign in (("a", 1.0), ("b", -1.0)):
        centre = axes @ translation([sign * offset, 0.0, (finger_bottom + finger_top) / 2])
        parts.append(Primitive("box", size, centre, TOOL_FINGER_RGB, f"tool_finger_{side}"))
    return [Primitive(p.shape, p.size, tool_pose @ p.pose, p.rgb, p.name) for p in parts]


# -- the bucket, the ROV, the seabed --------------------------------------------------------
def _drawn(solid: Solid, rgb: Sequence[float]) -> Primitive:
    return Primitive(solid.shape, solid.size, solid.pose, tuple(rgb), solid.name)


def bucket_parts(bucket: BucketConfig) -> list[Primitive]:
    """The floor and four walls (open at the top), base frame."""
    return [_drawn(solid, bucket.rgb) for solid in bucket_solids(bucket)]


def rov_parts(scene: SceneConfig) -> list[Primitive]:
    return [_drawn(solid, box.rgb) for solid, box in zip(rov_solids(scene), scene.rov, strict=True)]


def seabed_part(scene: SceneConfig) -> Primitive:
    return _drawn(seabed_solid(scene), SEABED_RGB)


# -- the cable ------------------------------------------------------------------------------
def cable_parts(cable: CableConfig) -> list[Primitive]:
    """One cylinder per polyline segment."""
    points = np.asarray(cable.points_m, float)
    parts = []
    for k, (p0, p1) in enumerate(itertools.pairwise(points)):
        axis = p1 - p0
        side = np.array([0.0, 0.0, 1.0]) if abs(unit(axis)[2]) < 0.9 else np.array([1.0, 0, 0])
        pose = frame((p0 + p1) / 2, side - np.dot(side, unit(axis)) * unit(axis), axis)
        size = (cable.radius_m, float(np.linalg.norm(axis)))
        parts.append(Primitive("cylinder", size, pose, CABLE_RGB, f"cable_{k}"))
    return parts


def cable_at(cable: CableConfig, at: int | float) -> tuple[np.ndarray, np.ndarray, float]:
    """(point m, unit tangent, arc length s m) at polyline index ``at`` (an int) or at arc
    length ``at`` m from the first point (a float, clipped to the cable)."""
    points = np.asarray(cable.points_m, float)
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    starts = np.concatenate([[0.0], np.cumsum(lengths)])
    if isinstance(at, bool) or not isinstance(at, int | float):
        raise TypeError(f"cable position must be a point index (int) or s in m (float): {at!r}")
    if isinstance(at, int):
        if not -len(points) <= at < len(points):
            raise IndexError(f"cable point index {at} outside 0 .. {len(points) - 1}")
        i = at % len(points)
        before, after = points[max(i - 1, 0)], points[min(i + 1, len(points) - 1)]
        return points[i].copy(), unit(after - before), float(starts[i])
    s = min(max(float(at), 0.0), float(starts[-1]))
    k = min(int(np.searchsorted(starts, s, side="right")) - 1, len(lengths) - 1)
    tangent = unit(points[k + 1] - points[k])
    return points[k] + (s - starts[k]) * tangent, tangent, s


def cable_closest(cable: CableConfig, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(closest point on the cable's axis m, unit tangent there, arc length s m) to p. At an
    inner vertex the tangent is that of `cable_at` (through the neighbouring points)."""
    points = np.asarray(cable.points_m, float)
    best: tuple[float, np.ndarray, float, int, float] | None = None
    s0 = 0.0
    for k, (p0, p1) in enumerate(itertools.pairwise(points)):
        axis = p1 - p0
        length = float(np.linalg.norm(axis))
        u = min(max(float(np.dot(p - p0, axis)) / (length * length), 0.0), 1.0)
        distance = float(np.linalg.norm(p - (p0 + u * axis)))
        if best is None or distance < best[0]:
            best = (distance, p0 + u * axis, s0 + u * length, k, u)
        s0 += length
    assert best is not None
    _, point, s, k, u = best
    length = float(np.linalg.norm(points[k + 1] - points[k]))
    for vertex, along in ((k, u * length), (k + 1, (1.0 - u) * length)):
        if along <= VERTEX_EPS_M:  # on a vertex: the tangent through its neighbours
            return point, cable_at(cable, vertex)[1], s
    return point, unit(points[k + 1] - points[k]), s
