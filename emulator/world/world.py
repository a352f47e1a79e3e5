"""The emulated world's state, its grasp physics and its contacts, stepped by the
emulator's control loop.

What it models, and no more (no gravity, no contact forces, no cable dynamics):

- the jaw closing on the tool's handle (rules in `grasp.py`): the handle stops the jaw at
  its diameter (`jaw_block_at`), and once the jaw is on it the tool is *seized*: the
  fingers centre the bar between them (a shift along the finger axis and a small turn, both
  within the tolerances), then the tool moves rigidly with the TCP. Opening the jaw wider
  than the handle plus `RELEASE_MARGIN_M` releases it where it is;
- the tool's own jaws closing on the cable: the cable stops them at its diameter
  (`tool_block_at`, a tool-opening fraction), and once they are on it the cable is
  *gripped*: the task is done. The cable itself never moves; opening the tool lets go;
- contact (rules in `contact.py`, stepped by `step_arm` only, which knows every link): a
  link, a finger or the carried tool touching a solid it is not meant to begins a
  contact, counted since the last reset; `contact_stops` are the joint angles the
  contacts let the arm reach, which the plant stops the joints at.

Every change of state appends exactly one `WorldEvent`. Methods are thread-safe: the
control loop steps the world while a harness reads `truth()` or calls `reset`/`place`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from protocol.urdf import Robot, load_robot

from . import geometry as geo
from .config import SceneConfig, validate_scene
from .contact import Contact, ContactMonitor, Frozen, Grips, Nearness
from .grasp import (
    RELEASE_MARGIN_M,
    SEIZE_EPS_M,
    Clamp,
    Fit,
    cable_fit,
    finger_faces,
    handle_fit,
)

EventKind = Literal[
    "jaw_opened",
    "jaw_closed",
    "tool_seized",
    "tool_released",
    "tool_closed",
    "tool_opened",
    "cable_gripped",
    "cable_released",
    "scene_reset",
    "object_placed",
    "contact_began",
    "contact_ended",
]
JAW_MOTION_EPS_M = 1e-5  # smaller opening changes between steps are not motion
REACH_ROUNDING_M = 1e-6  # far above the rounding of a computed distance, far below a grasp
TOOL_MOTION_EPS = 1e-4  # the same for the tool, as a fraction of its stroke
ROTATION_TOLERANCE = 1e-6  # a placed pose's rotation must be orthonormal to this
BOARD_FRAMES = ("base", "tcp")


@dataclass(frozen=True)
class WorldEvent:
    """A change of the world's state. ``time_s``: emulator elapsed time, s; ``wall_time``:
    time.time(), s. ``jaw_opened``/``jaw_closed`` (and ``tool_...``) mark the moment the
    fingers start to move open/closed: the operator's switch events of paper Sec. 5."""

    time_s: float
    wall_time: float
    kind: EventKind
    detail: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "time_s": self.time_s,
            "wall_time": self.wall_time,
            "kind": self.kind,
            "detail": dict(self.detail),
        }


class _Motion:
    """The direction an opening last moved in: "opened" or "closed" (None before any)."""

    def __init__(self, eps: float) -> None:
        self.eps = eps
        self.previous: float | None = None
        self.direction: str | None = None

    def update(self, value: float) -> tuple[str | None, bool]:
        """(the new direction if it changed, whether the value fell this step)."""
        previous, self.previous = self.previous, value
        if previous is None or abs(value - previous) <= self.eps:
            return None, False
        direction = "opened" if value > previous else "closed"
        changed = direction != self.direction
        self.direction = direction
        return (direction if changed else None), direction == "closed"


class World:
    """The tool, the cable and what the arm does to them (see the module docstring)."""

    def __init__(self, scene: SceneConfig, robot: Robot | None = None) -> None:
        validate_scene(scene)
        self.scene = scene
        self.robot = robot if robot is not None else load_robot()
        self._faces = finger_faces(self.robot)
        self._tcp = geo.LinkPose(self.robot, "tcp")
        self._lock = threading.RLock()
        self._initial = geo.initial_tool_pose(scene)
        tool = scene.tool
        stroke_m = (tool.jaws.open_gap_mm - tool.jaws.closed_gap_mm) / 1000
        cable_fraction = (2 * scene.cable.radius_m - tool.jaws.closed_gap_mm / 1000) / stroke_m
        self._jaw = Clamp(2 * tool.handle.radius_m, SEIZE_EPS_M, RELEASE_MARGIN_M)
        self._tool = Clamp(cable_fraction, SEIZE_EPS_M / stroke_m, RELEASE_MARGIN_M / stroke_m)
        self._jaw_motion = _Motion(JAW_MOTION_EPS_M)
        self._tool_motion = _Motion(TOOL_MOTION_EPS)
        self.tool_pose: np.ndarray = self._initial.copy()
        self.tool_in_tcp: np.ndarray | None = None
        """The tool's pose in the TCP frame while seized (fixed), else None."""
        self.events: list[WorldEvent] = []
        self._now_s = 0.0
        self._cable_memo: tuple[bytes, Fit, float] | None = None
        self._last_fit: tuple[bytes, float] = (b"", 0.0)
        """The last handle fit's tool pose and how much farther than the position tolerance
        the TCP then was from the handle (negative: within it), m."""
        self._reach_memo: tuple[list[float], bytes, float] | None = None
        """(joint angles, tool pose, clearance) at the last TCP pose `step_arm` computed."""
        self._contact = ContactMonitor(scene, self.robot)
        self.contacts_begun = 0
        """Contacts begun since the world was made or last reset."""
        self.board_pose: np.ndarray | None = None
        """The calibration board's frame (`protocol.board`), 4x4, in `board_frame`: the
        base frame, or the TCP's (held in the jaw, moving with it); None: no board. Only
        the cameras see it: it takes no part in contact or grasps."""
        self.board_frame = "base"

    # -- state -------------------------------------------------------------------------------
    @property
    def seized(self) -> bool:
        return self._jaw.held

    @property
    def cable_gripped(self) -> bool:
        return self._tool.held

    def jaw_block_at(self) -> float | None:
        """Jaw opening (m) the handle stops the closing jaw at, or None (nothing between)."""
        return self._jaw.block_at

    def tool_block_at(self) -> float | None:
        """Tool opening (0..1) the cable stops the closing tool at, or None."""
        return self._tool.block_at

    def contact_stops(self) -> tuple[list[float], list[float]]:
        """Per arm joint, the lowest and highest angle (rad) the contacts let it reach
        (infinite where none blocks it): the plant's contact stops."""
        with self._lock:
            return self._contact.stops()

    @property
    def contacts(self) -> list[Contact]:
        """The contacts now (intended touching is none)."""
        with self._lock:
            return self._contact.contacts

    def frozen_contact(self) -> Frozen | None:
        """The contact monitor's state for `nearest`, copied under the world's lock."""
        with self._lock:
            return self._contact.frozen()

    def nearest(self, frozen: Frozen, count: int) -> list[Nearness]:
        """The arm's ``count`` nearest pairs at ``frozen``, measured outside the lock."""
        return self._contact.nearest(frozen, count)

    def link_frames(self, joint_positions: Sequence[float], jaw_m: float) -> dict[str, np.ndarray]:
        """Every link's 4x4 pose for the arm joint angles (rad) and finger travel (m)."""
        return geo.arm_link_frames(self.robot, joint_positions, jaw_m)

    def tcp_frame(self, joint_positions: Sequence[float], jaw_m: float) -> np.ndarray:
        """The TCP's 4x4 pose (base frame), as ``link_frames(...)["tcp"]``, cheaper: the
        only link pose `step` uses."""
        return self._tcp(joint_positions, jaw_m)

    # -- the step ----------------------------------------------------------------------------
    def step(
        self,
        now_s: float,
        link_frames: dict[str, np.ndarray],
        jaw_opening_m: float,
        jaw_closing: bool,
        tool_opening: float,
        tool_closing: bool,
    ) -> None:
        """Advance to ``now_s`` (emulator elapsed, s) with the true arm link frames (4x4,
        base; only "tcp" is used), the jaw's opening (m, = 2 x finger travel), the tool's
        opening (0..1), and whether each is commanded to close. The grasps only: contact
        needs the joint angles (`step_arm`)."""
        with self._lock:
            tcp = np.asarray(link_frames["tcp"], dtype=float)
            self._advance(now_s, tcp, jaw_opening_m, jaw_closing, tool_opening, tool_closing)

    def step_arm(
        self,
        now_s: float,
        joint_positions: Sequence[float],
        jaw_opening_m: float,
        jaw_closing: bool,
        tool_opening: float,
        tool_closing: bool,
    ) -> None:
        """`step` with the arm's joint angles (rad) for its link frames. The TCP pose
        and the handle's fit, most of a step's cost, are left out while the jaw provably
        cannot reach the handle: nothing is seized or between the fingers, the tool has
        not moved, and the TCP has moved less since its last pose computed here than it
        then stood outside the handle's position tolerance (the fit's distance is the TCP
        point's to the handle's axis segment, which moves no more than the point does).
        Then the contacts, with the tool where the grasps have left it."""
        with self._lock:
            q = [float(v) for v in joint_positions]
            tcp = None if self._out_of_reach(q) else self.tcp_frame(q, jaw_opening_m / 2)
            self._advance(now_s, tcp, jaw_opening_m, jaw_closing, tool_opening, tool_closing)
            if tcp is not None:
                self._reach_memo = (q, *self._last_fit)
            self._step_contact(q, jaw_opening_m / 2, tool_opening)

    def _step_contact(self, q: list[float], jaw_m: float, tool_opening: float) -> None:
        grips = Grips(
            tool_held=self.tool_in_tcp is not None,
            jaw_on_tool=self._jaw.between or self._jaw.held,
            tool_on_cable=self._tool.between or self._tool.held,
        )
        began, ended = self._contact.update(
            q, jaw_m, self.tool_pose, self.tool_in_tcp, tool_opening, grips
        )
        for contact in ended:
            self._event("contact_ended", bodies=list(contact.bodies))
        for contact in began:
            self.contacts_begun += 1
            self._event("contact_began", **contact.to_dict())

    def _out_of_reach(self, joint_positions: list[float]) -> bool:
        memo = self._reach_memo
        if memo is None or self.tool_in_tcp is not None or self._jaw.held or self._jaw.between:
            return False
        q, pose, clearance = memo
        if pose != self.tool_pose.tobytes():
            return False
        return self._tcp.shift_bound_m(q, joint_positions) < clearance - REACH_ROUNDING_M

    def _advance(
        self,
        now_s: float,
        tcp: np.ndarray | None,
        jaw_opening_m: float,
        jaw_closing: bool,
        tool_opening: float,
        tool_closing: bool,
    ) -> None:
        """The step, ``tcp`` None where the jaw is out of the handle's reach."""
        self._now_s = now_s
        jaw_turn, jaw_fell = self._jaw_motion.update(jaw_opening_m)
        if jaw_turn:
            self._event(f"jaw_{jaw_turn}", opening_m=jaw_opening_m)
        tool_turn, tool_fell = self._tool_motion.update(tool_opening)
        if tool_turn:
            self._event(f"tool_{tool_turn}", opening=tool_opening)
        if self.tool_in_tcp is not None:
            self.tool_pose = tcp @ self.tool_in_tcp
        self._step_handle(tcp, jaw_opening_m, jaw_closing or jaw_fell)
        self._step_cable(tool_opening, tool_closing or tool_fell)

    def _step_handle(self, tcp: np.ndarray | None, opening_m: float, closing: bool) -> None:
        if tcp is None:  # out of reach, so not within: the clamp judges it so
            self._jaw.update(False, False, opening_m, closing)
            return
        fit = handle_fit(self.scene, self._faces, self.tool_pose, tcp)
        tolerance_m = self.scene.grasp.handle_position_tolerance_mm / 1000
        self._last_fit = (self.tool_pose.tobytes(), fit.distance_m - tolerance_m)
        fits = fit.fits(self.scene.tool.handle.radius_m, opening_m)
        change = self._jaw.update(fit.within, fits, opening_m, closing)
        if change == "held":
            self.tool_pose = _centred(self.tool_pose, tcp, fit.offset_m, self.scene)
            self.tool_in_tcp = np.linalg.inv(tcp) @ self.tool_pose
            self._event(
                "tool_seized",
                opening_m=opening_m,
                offset_mm=[round(1000 * float(v), 3) for v in fit.offset_m],
                angle_deg=round(math.degrees(fit.angle_rad), 3),
            )
        elif change == "released":
            self.tool_in_tcp = None
            self._event("tool_released", opening_m=opening_m, **_pose_detail(self.tool_pose))

    def _step_cable(self, opening: float, closing: bool) -> None:
        fit, s = self._cable_fit()
        gap = geo.tool_gap_m(self.scene.tool, opening)
        fits = fit.fits(self.scene.cable.radius_m, gap)
        change = self._tool.update(fit.within, fits, opening, closing)
        if change == "held":
            point, _, _ = geo.cable_at(self.scene.cable, s)
            self._event(
                "cable_gripped",
                opening=opening,
                s_m=round(s, 6),
                point_m=[round(float(v), 6) for v in point],
                distance_mm=round(1000 * fit.distance_m, 3),
                angle_deg=round(math.degrees(fit.angle_rad), 3),
                tool_seized=self.seized,
            )
        elif change == "released":
            self._event("cable_released", opening=opening)

    def _cable_fit(self) -> tuple[Fit, float]:
        """`cable_fit` for the tool's pose, remembered while the tool does not move (it
        lies in its bucket most of the time; the cable never moves)."""
        key = self.tool_pose.tobytes()
        if self._cable_memo is None or self._cable_memo[0] != key:
            self._cable_memo = (key, *cable_fit(self.scene, self.tool_pose))
        return self._cable_memo[1], self._cable_memo[2]

    # -- the harness -------------------------------------------------------------------------
    def reset(self) -> None:
        """Put the tool back in its bucket, nothing seized or gripped, no contact counted."""
        with self._lock:
            self.tool_pose = self._initial.copy()
            self.tool_in_tcp = None
            self._jaw.reset()
            self._tool.reset()
            # A contact that lasts through the reset begins again at the next step.
            for contact in self._contact.forget():
                self._event("contact_ended", bodies=list(contact.bodies), reason="scene reset")
            self.contacts_begun = 0
            self.board_pose, self.board_frame = None, "base"
            self._event("scene_reset")

    def place(self, name: str, pose: np.ndarray | None, frame: str = "base") -> None:
        """Move object ``name`` ("tool" or "board") to ``pose`` (4x4 in ``frame``: "base",
        or for the board "tcp", held in the jaw). The tool is refused with ValueError while
        the jaw holds it; a gripped cable is let go first. A board ``pose`` None takes it
        away."""
        if name not in ("tool", "board"):
            raise ValueError(f"cannot place {name!r}: the movable objects are 'tool' and 'board'")
        allowed = BOARD_FRAMES if name == "board" else ("base",)
        if frame not in allowed:
            raise ValueError(f"{name} poses are given in {' or '.join(allowed)}, not {frame!r}")
        if name == "board" and pose is None:
            with self._lock:
                self.board_pose = None
                self._event("object_placed", name=name, removed=True)
            return
        pose = _checked_pose(pose)
        if name == "board":
            with self._lock:
                self.board_pose, self.board_frame = pose, frame
                self._event("object_placed", name=name, frame=frame, **_pose_detail(pose))
            return
        with self._lock:
            if self.seized:
                raise ValueError("the tool is seized by the jaw: open the jaw to release it first")
            if self.cable_gripped:
                self._tool.reset()
                self._event("cable_released", reason="tool placed")
            self._jaw.reset()
            self.tool_pose = pose
            self._event("object_placed", name=name, **_pose_detail(pose))

    def truth(self) -> dict[str, Any]:
        """The world's state as JSON-ready data (poses 4x4 nested lists, m)."""
        with self._lock:
            centre, _ = geo.handle_axis(self.scene.tool, self.tool_pose)
            return {
                "time_s": self._now_s,
                "tool": _pose_detail(self.tool_pose),
                "handle_position_m": centre.tolist(),
                "seized": self.seized,
                "tool_in_tcp": None if self.tool_in_tcp is None else self.tool_in_tcp.tolist(),
                "cable_gripped": self.cable_gripped,
                "contacts_begun": self.contacts_begun,
                "contacts": [c.to_dict() for c in self._contact.contacts],
                "board": None
                if self.board_pose is None
                else {"frame": self.board_frame, **_pose_detail(self.board_pose)},
                "events": [e.to_dict() for e in self.events],
            }

    def _event(self, kind: str, **detail: Any) -> None:
        self.events.append(WorldEvent(self._now_s, time.time(), kind, detail))


def _checked_pose(pose: Any) -> np.ndarray:
    pose = np.array(pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"pose must be a finite 4x4 transform, got shape {pose.shape}")
    R = pose[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOLERANCE) or np.linalg.det(R) < 0:
        raise ValueError("pose's rotation must be orthonormal and right-handed")
    return pose


def _pose_detail(pose: np.ndarray) -> dict[str, Any]:
    return {
        "pose": pose.tolist(),
        "position_m": pose[:3, 3].tolist(),
        "quaternion_xyzw": Rotation.from_matrix(pose[:3, :3]).as_quat().tolist(),
    }


def _centred(
    tool_pose: np.ndarray, tcp: np.ndarray, offset: np.ndarray, scene: SceneConfig
) -> np.ndarray:
    """The tool as the closing fingers leave it: the handle's axis turned parallel to the
    fingers' faces (about its point nearest the TCP) and moved onto their mid-plane."""
    y = tcp[:3, 1]
    _, axis = geo.handle_axis(scene.tool, tool_pose)
    flat = geo.unit(axis - np.dot(axis, y) * y)
    turn = np.cross(axis, flat)
    angle = math.asin(min(1.0, float(np.linalg.norm(turn))))
    pivot = tcp[:3, 3] + tcp[:3, :3] @ offset
    moved = np.eye(4)
    if angle > 1e-12:
        moved[:3, :3] = Rotation.from_rotvec(geo.unit(turn) * angle).as_matrix()
    moved[:3, 3] = pivot - moved[:3, :3] @ pivot - float(offset[1]) * y
    return moved @ tool_pose
