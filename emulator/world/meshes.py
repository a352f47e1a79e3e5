"""What the camera renderer draws: the scene as boxes, cylinders and a plane.

`scene_primitives` lists, in this order: the seabed (sand), the ROV's boxes (their
configured colours: white/grey frame), the bucket's floor and walls (blue), the gripping
tool (dark body and yoke, orange handle, red fingers at their opening), the cable (one
dark cylinder per segment) and the arm from the URDF's visuals (yellow links, steel jaw,
grey base) at the given link frames. `SceneState` is what the emulator's control process
sends the camera process each frame; `primitives_for` turns it into primitives.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.board import BoardSpec
from protocol.urdf import Robot, load_robot, origin_matrix

from . import geometry as geo
from .config import SceneConfig
from .geometry import Primitive

__all__ = [
    "FixedSolids",
    "Primitive",
    "SceneState",
    "arm_primitives",
    "board_primitive",
    "primitives_for",
    "scene_primitives",
]

N_ARM_JOINTS = len(load_robot().arm_joints)  # from the URDF: the renderer loads no DBC


@dataclass(frozen=True)
class FixedSolids:
    """The solids that never move, built once per scene (a renderer drawing frame after
    frame reuses them): those listed before the tool and those after it."""

    before_tool: tuple[Primitive, ...]
    after_tool: tuple[Primitive, ...]

    @classmethod
    def of(cls, scene: SceneConfig) -> FixedSolids:
        before = (geo.seabed_part(scene), *geo.rov_parts(scene), *geo.bucket_parts(scene.bucket))
        return cls(before, tuple(geo.cable_parts(scene.cable)))


def scene_primitives(
    scene: SceneConfig,
    robot: Robot,
    link_frames: Mapping[str, np.ndarray],
    tool_pose: np.ndarray,
    tool_opening: float,
    fixed: FixedSolids | None = None,
) -> list[Primitive]:
    """Every solid in the world. ``link_frames``: 4x4 link poses (base frame, as from
    `protocol.urdf.link_poses`); ``tool_pose``: the tool frame, 4x4; ``tool_opening``: 0..1;
    ``fixed``: `FixedSolids.of` this scene, if kept."""
    fixed = FixedSolids.of(scene) if fixed is None else fixed
    return [
        *fixed.before_tool,
        *geo.tool_parts(scene.tool, np.asarray(tool_pose, float), tool_opening),
        *fixed.after_tool,
        *arm_primitives(robot, link_frames),
    ]


def arm_primitives(robot: Robot, link_frames: Mapping[str, np.ndarray]) -> list[Primitive]:
    """The URDF's visuals, each at its link's frame times its visual origin."""
    parts = []
    for k, visual in enumerate(robot.visuals):
        pose = np.asarray(link_frames[visual.link], float) @ origin_matrix(visual.origin)
        name = f"arm_{visual.link}_{k}"
        parts.append(Primitive(visual.shape, visual.size, pose, visual.rgba[:3], name))
    return parts


@dataclass(frozen=True)
class SceneState:
    """One moment of the moving parts: elapsed time (s), the arm's joint angles (rad),
    each finger's travel ``jaw_m`` (m; the jaw opening is twice it), the tool's opening
    (0 closed .. 1 open), the tool's pose (4x4, base frame, nested tuples) and the
    calibration board's pose in ``board_frame`` ("base" or "tcp"; None: no board)."""

    time_s: float
    joint_positions: tuple[float, ...]
    jaw_m: float
    tool_opening: float
    tool_pose: tuple[tuple[float, ...], ...]
    board_pose: tuple[tuple[float, ...], ...] | None = None
    board_frame: str = "base"

    def __post_init__(self) -> None:
        joints = tuple(float(q) for q in self.joint_positions)
        if len(joints) != N_ARM_JOINTS:
            raise ValueError(f"joint_positions must hold {N_ARM_JOINTS} angles, got {len(joints)}")
        pose = np.asarray(self.tool_pose, dtype=float)
        if pose.shape != (4, 4):
            raise ValueError(f"tool_pose must be 4x4, got shape {pose.shape}")
        object.__setattr__(self, "time_s", float(self.time_s))
        object.__setattr__(self, "joint_positions", joints)
        object.__setattr__(self, "jaw_m", float(self.jaw_m))
        object.__setattr__(self, "tool_opening", float(self.tool_opening))
        object.__setattr__(self, "tool_pose", tuple(tuple(row) for row in pose.tolist()))
        if self.board_pose is not None:
            board = np.asarray(self.board_pose, dtype=float)
            if board.shape != (4, 4):
                raise ValueError(f"board_pose must be 4x4, got shape {board.shape}")
            object.__setattr__(self, "board_pose", tuple(tuple(r) for r in board.tolist()))
        if self.board_frame not in ("base", "tcp"):
            raise ValueError(f"board_frame must be 'base' or 'tcp', got {self.board_frame!r}")

    def tool_matrix(self) -> np.ndarray:
        return np.array(self.tool_pose, dtype=float)

    def pose(self) -> tuple:
        """Everything but the time: two states with equal poses have the same solids."""
        pose = (self.joint_positions, self.jaw_m, self.tool_opening, self.tool_pose)
        return (*pose, self.board_pose, self.board_frame)

    def to_dict(self) -> dict[str, Any]:
        return {
            "time_s": self.time_s,
            "joint_positions": list(self.joint_positions),
            "jaw_m": self.jaw_m,
            "tool_opening": self.tool_opening,
            "tool_pose": [list(row) for row in self.tool_pose],
            "board_pose": None if self.board_pose is None else [list(r) for r in self.board_pose],
            "board_frame": self.board_frame,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SceneState:
        fields = ("time_s", "joint_positions", "jaw_m", "tool_opening", "tool_pose")
        missing = [f for f in fields if f not in data]
        if missing:
            raise ValueError(f"scene state lacks {', '.join(missing)}")
        optional = {f: data[f] for f in ("board_pose", "board_frame") if f in data}
        return cls(**{f: data[f] for f in fields}, **optional)


def primitives_for(
    scene: SceneConfig, robot: Robot, state: SceneState, fixed: FixedSolids | None = None
) -> list[Primitive]:
    """`scene_primitives` for one `SceneState`, link frames from `protocol.urdf.link_poses`."""
    frames = geo.arm_link_frames(robot, state.joint_positions, state.jaw_m)
    tool = state.tool_matrix()
    parts = scene_primitives(scene, robot, frames, tool, state.tool_opening, fixed)
    if state.board_pose is not None:
        board = np.asarray(state.board_pose, float)
        if state.board_frame == "tcp":
            board = np.asarray(frames["tcp"], float) @ board
        parts.append(board_primitive(scene.board, board))
    return parts


BOARD_RGB = (0.92, 0.92, 0.92)  # the print's white; its black is the texture's 0
BOARD_NAME = "board"


def board_primitive(board: BoardSpec, pose: np.ndarray) -> Primitive:
    """The board as a printed plane (named `BOARD_NAME`, textured with `board.image()`)
    for its frame ``pose`` (4x4, base; origin at the print's corner, `protocol.board`)."""
    width, height = board.size_m
    centre = np.eye(4)
    centre[:2, 3] = width / 2, height / 2
    return Primitive("plane", (width, height), pose @ centre, BOARD_RGB, BOARD_NAME)
