"""The grasp rules: when an object lies between a gripper's fingers, and the latch that
turns "between the fingers" plus "fingers closed onto it" into "held".

A gripper has a frame like the TCP's: origin at the grip centre, x = approach (toward the
fingertips), y = the finger travel axis, z = x x y. An object is a round bar (the tool's
handle; the cable) given by its axis. It is *within* the gripper when, with ``o`` the
point of its axis nearest the grip centre, in gripper coordinates:

1. ``|o| <= position tolerance`` (the handle's axis is a segment: its length counts);
2. the axis' angle to the gripper's z (handle) or to the plane normal to y (cable) is at
   most the angle tolerance;
3. the axis passes between the finger faces: projected onto the fingers' plane (x, z), its
   line crosses the faces' rectangle ``x_min .. x_max, z_min .. z_max`` (so the fingertips
   reach past it; for the arm the rectangle comes from the URDF's finger boxes);

and it *fits* between them at an opening when ``|o_y| + radius <= opening / 2``. The angle
is not used to widen the bar's footprint: at the tolerances (15 deg) the error is small.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.urdf import Robot, link_poses, origin_matrix

from . import geometry as geo
from .config import SceneConfig

SEIZE_EPS_M = 0.5e-3
"""The fingers are on the object when the gap is within this of its diameter, m."""
RELEASE_MARGIN_M = 2.0e-3
"""Opening this much wider than the object's diameter lets go of it, m."""
FINGER_LINKS = ("jaw_left_finger", "jaw_right_finger")


@dataclass(frozen=True)
class Fit:
    """Where an object's axis lies in a gripper's frame (see the module docstring)."""

    offset_m: np.ndarray
    """o: the axis point nearest the grip centre, gripper coordinates (x, y, z), m."""
    distance_m: float
    angle_rad: float
    within: bool
    reason: str
    """Empty when within; otherwise which rule failed, with the numbers."""

    def fits(self, radius_m: float, opening_m: float) -> bool:
        return abs(float(self.offset_m[1])) + radius_m <= opening_m / 2


Faces = tuple[float, float, float, float]
"""The finger faces' rectangle in gripper coordinates: x_min, x_max, z_min, z_max, m."""


def finger_faces(robot: Robot) -> Faces:
    """The jaw's finger faces in TCP coordinates (x_min, x_max, z_min, z_max), from the
    URDF's finger boxes, m."""
    poses = link_poses(robot, {})
    to_tcp = np.linalg.inv(poses["tcp"])
    corners = []
    for visual in robot.visuals:
        if visual.link in FINGER_LINKS:
            p = geo.Primitive(
                visual.shape,
                visual.size,
                poses[visual.link] @ origin_matrix(visual.origin),
                visual.rgba[:3],
                visual.link,
            )
            corners.append(geo.transform_points(to_tcp, p.corners()))
    if not corners:
        raise ValueError(f"no finger visuals ({', '.join(FINGER_LINKS)}) in {robot.name}")
    lo, hi = geo.aabb(np.vstack(corners))
    return float(lo[0]), float(hi[0]), float(lo[2]), float(hi[2])


def handle_fit(scene: SceneConfig, faces: Faces, tool_pose: np.ndarray, tcp: np.ndarray) -> Fit:
    """The tool's handle relative to the arm's jaw at TCP pose ``tcp``."""
    centre, axis = geo.handle_axis(scene.tool, tool_pose)
    half = scene.tool.handle.length_m / 2
    along = min(max(float(np.dot(tcp[:3, 3] - centre, axis)), -half), half)
    offset = tcp[:3, :3].T @ (centre + along * axis - tcp[:3, 3])
    direction = tcp[:3, :3].T @ axis
    tol = scene.grasp
    return _fit(
        offset,
        direction,
        math.acos(min(1.0, abs(float(direction[2])))),
        tol.handle_position_tolerance_mm / 1000,
        math.radians(tol.handle_angle_tolerance_deg),
        faces,
        "handle axis to TCP z",
    )


def cable_fit(scene: SceneConfig, tool_pose: np.ndarray) -> tuple[Fit, float]:
    """(the cable relative to the tool's jaws, arc length m of its nearest point)."""
    centre, travel = geo.tool_grip(scene.tool, tool_pose)
    approach = -tool_pose[:3, 2]
    point, tangent, s = geo.cable_closest(scene.cable, centre)
    axes = np.column_stack([approach, travel, np.cross(approach, travel)])
    offset, direction = axes.T @ (point - centre), axes.T @ tangent
    jaws = scene.tool.jaws
    half_width = jaws.finger_width_m / 2
    faces = (jaws.tip_beyond_m - jaws.finger_length_m, jaws.tip_beyond_m, -half_width, half_width)
    tol = scene.grasp
    fit = _fit(
        offset,
        direction,
        math.asin(min(1.0, abs(float(direction[1])))),
        tol.cable_tolerance_mm / 1000,
        math.radians(tol.cable_angle_tolerance_deg),
        faces,
        "cable to the fingers' plane",
    )
    return fit, s


def _fit(
    offset: np.ndarray,
    direction: np.ndarray,
    angle: float,
    position_tolerance: float,
    angle_tolerance: float,
    faces: Faces,
    angle_name: str,
) -> Fit:
    distance = math.sqrt(float(np.dot(offset, offset)))  # np.linalg.norm's sum, cheaper
    reason = ""
    if distance > position_tolerance:
        reason = f"{1000 * distance:.1f} mm from the grip centre > {1000 * position_tolerance:g}"
    elif angle > angle_tolerance:
        reason = f"{angle_name} {math.degrees(angle):.1f} deg > {math.degrees(angle_tolerance):g}"
    elif not _crosses(offset, direction, faces):
        x0, x1, z0, z1 = (1000 * f for f in faces)
        reason = (
            f"its axis passes outside the fingers' faces (x {x0:.0f} .. {x1:.0f}, "
            f"z {z0:.0f} .. {z1:.0f} mm): the fingers do not reach round it"
        )
    return Fit(offset, distance, angle, not reason, reason)


def _crosses(offset: np.ndarray, direction: np.ndarray, faces: Faces) -> bool:
    """Whether the line through ``offset`` along ``direction``, projected onto the (x, z)
    plane, meets the rectangle ``faces``: its corners are not all on one side of it."""
    x0, x1, z0, z1 = faces
    d = np.array([direction[0], direction[2]])
    p = np.array([offset[0], offset[2]])
    if np.linalg.norm(d) < 1e-9:  # the axis runs along the finger travel
        return bool(x0 <= p[0] <= x1 and z0 <= p[1] <= z1)
    normal = np.array([-d[1], d[0]])
    signed = [float(normal @ (np.array([x, z]) - p)) for x in (x0, x1) for z in (z0, z1)]
    return min(signed) <= 0.0 <= max(signed)


@dataclass
class Clamp:
    """Fingers closing on one round object, in the gripper's own opening units.

    ``between`` latches when the object is within and fits between the fingers while they
    are open wider than it (so a jaw already narrower cannot get round it) and unlatches
    when it leaves. While between or held, the object stops the fingers at ``block``
    (its diameter). It is held once the fingers, closing, are on it; a wider opening than
    ``block + margin`` lets go.
    """

    block: float
    eps: float
    margin: float
    between: bool = False
    held: bool = False

    @property
    def block_at(self) -> float | None:
        return self.block if self.between or self.held else None

    def update(self, within: bool, fits: bool, opening: float, closing: bool) -> str | None:
        """Advance with the gripper's opening; "held" or "released" on a change, else None."""
        if self.held:
            if opening > self.block + self.margin:
                self.held = self.between = False
                return "released"
            return None
        if within and fits and opening > self.block + self.eps:
            self.between = True
        elif not within or opening < self.block - self.eps:
            self.between = False
        if self.between and closing and opening <= self.block + self.eps:
            self.held = True
            return "held"
        return None

    def reset(self) -> None:
        self.between = self.held = False
