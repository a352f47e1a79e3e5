"""Canonical poses of the cable gripping task (paper Sec. 5): what a scripted operator aims at.

All poses are 4x4 in the base frame, m. TCP frames follow the URDF: x = approach (out of
the jaw), y = the finger travel axis, z = x x y. A grasp pose puts the TCP at the handle's
centre with the approach along the tool's axis (down the tool, toward its jaws) and the
handle along TCP z, so the fingers close across the bar; the seized tool's jaws are then
T_tool = ``tool.length_mm`` beyond the TCP along the approach, as paper eq. 5 assumes.

Of the two TCP frames that fit (rolled by 180 deg about the approach), these functions
pick the one whose z points to the left of the approach's horizontal direction (base +y
for an approach straight forward), so seizing and placing need the same wrist roll.
"""

from __future__ import annotations

import math

import numpy as np

from . import geometry as geo
from .config import SceneConfig

CABLE_APPROACH_PITCH_DEG = 45.0
"""The seized tool comes down on the cable this far below horizontal, along the cable."""

UP = np.array([0.0, 0.0, 1.0])


def handle_pose(scene: SceneConfig, tool_pose: np.ndarray | None = None) -> np.ndarray:
    """The handle's frame: origin at its centre, x along the bar, z along the tool from its
    jaws to the handle. ``tool_pose`` defaults to the tool's initial pose."""
    tool_pose = geo.initial_tool_pose(scene) if tool_pose is None else tool_pose
    centre, axis = geo.handle_axis(scene.tool, tool_pose)
    return geo.frame(centre, axis, tool_pose[:3, 2])


def handle_grasp_pose(scene: SceneConfig, tool_pose: np.ndarray | None = None) -> np.ndarray:
    """The TCP pose that seizes the handle: at its centre, approach down the tool's axis,
    z along the bar (so the fingers, along y, close across it)."""
    tool_pose = geo.initial_tool_pose(scene) if tool_pose is None else tool_pose
    centre, axis = geo.handle_axis(scene.tool, tool_pose)
    approach = -tool_pose[:3, 2]
    return geo.frame(centre, approach, _leftward(axis, approach))


def canonical_tool_in_tcp(scene: SceneConfig) -> np.ndarray:
    """The tool's pose in the TCP frame after a seize at `handle_grasp_pose`, 4x4."""
    tool_pose = geo.initial_tool_pose(scene)
    return np.linalg.inv(handle_grasp_pose(scene, tool_pose)) @ tool_pose


def cable_point(scene: SceneConfig, point_index_or_s: int | float) -> tuple[np.ndarray, np.ndarray]:
    """(point m, unit tangent) of the cable's axis at a polyline point index (an int) or at
    an arc length s in m from its first point (a float)."""
    point, tangent, _ = geo.cable_at(scene.cable, point_index_or_s)
    return point, tangent


def cable_grip_tool_pose(
    scene: SceneConfig,
    point_index_or_s: int | float,
    approach_pitch_deg: float = CABLE_APPROACH_PITCH_DEG,
) -> np.ndarray:
    """The tool pose with its jaws' grip centre on the cable's axis at a point index (int)
    or arc length s m (float): fingers straddling the cable horizontally, the tool coming
    down ``approach_pitch_deg`` below horizontal along the cable, heading away from the
    arm's base."""
    point, tangent = cable_point(scene, point_index_or_s)
    along = tangent - np.dot(tangent, UP) * UP
    if np.linalg.norm(along) < 1e-6:
        raise ValueError(f"the cable is vertical at {point_index_or_s!r}: no grip heading")
    along = geo.unit(along)
    if np.dot(along[:2], point[:2]) < 0.0:  # head away from the base
        along = -along
    pitch = math.radians(approach_pitch_deg)
    approach = math.cos(pitch) * along - math.sin(pitch) * UP
    travel = np.cross(UP, along)  # horizontal, across the cable
    length = geo.tool_length_m(scene.tool)
    tool_pose = np.eye(4)
    # The tool's (t, w, z) axes: finger travel across the cable, z = -approach.
    R_target = np.column_stack([travel, np.cross(-approach, travel), -approach])
    tool_pose[:3, :3] = R_target @ geo.tool_jaw_axes(scene.tool).T
    tool_pose[:3, 3] = point - length * approach
    return tool_pose


def cable_grip_tcp_pose(
    scene: SceneConfig,
    point_index_or_s: int | float,
    approach_pitch_deg: float = CABLE_APPROACH_PITCH_DEG,
    tool_in_tcp: np.ndarray | None = None,
) -> np.ndarray:
    """The TCP pose that puts the seized tool's jaws around the cable at a point index (int)
    or arc length s m (float), see `cable_grip_tool_pose`. ``tool_in_tcp``: the actual
    seized offset (`World.tool_in_tcp`); default: as if seized at `handle_grasp_pose`, TCP
    z left of the approach. Either way the tool ends at `cable_grip_tool_pose`."""
    tool_pose = cable_grip_tool_pose(scene, point_index_or_s, approach_pitch_deg)
    if tool_in_tcp is not None:
        return tool_pose @ np.linalg.inv(tool_in_tcp)
    return handle_grasp_pose(scene, tool_pose)


def _leftward(axis: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """``axis`` or ``-axis``, whichever points left of the approach's horizontal heading."""
    heading = approach - np.dot(approach, UP) * UP
    left = np.cross(UP, heading) if np.linalg.norm(heading) > 1e-6 else np.array([0, 1.0, 0])
    return axis if np.dot(axis, left) >= 0.0 else -axis
