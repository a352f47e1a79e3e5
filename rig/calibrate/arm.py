"""The arm for the hand-eye views: postures checked before moving, driven over CAN.

The board is held in the jaw. The postures are small motions about three postures in
front of the cameras (`CENTRES_DEG`: the board upright to both cameras about 1.9 m away),
each joint's and pairs of wrist joints': every one inside the soft joint limits and, with the
board as a thin box held at the TCP, clear of the site and of the arm itself along the
straight joint-space path from the centre and back (`backend.collision`, the backend's
margins). `ArmDriver` moves the arm the way the backend's loop does, as joint velocity
frames at 100 Hz (straight in joint space, speed-limited, the valves' deadband made up),
and reads where it is from the joint feedback: those angles, not the targets, and the
URDF's forward kinematics give the TCP poses the hand-eye solve uses.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.collision import GRIP_BODIES
from backend.collision.site import SiteClearance
from backend.config import CollisionConfig
from backend.kinematics import ArmKinematics
from protocol import timing
from protocol.board import BoardSpec
from protocol.client import UW3Client
from protocol.messages import (
    ControllerState,
    JointPositions,
    JointVelocities,
    MotionCommand,
    Request,
)
from protocol.site import SiteConfig

# Postures in front of the cameras, the board upright to both about 1.9 m away, at
# three places of the work area: motions about one place alone leave the cameras'
# position and their tilt traded against each other (a few mm at this distance).
CENTRES_DEG = (
    (-10.7, 74.6, -59.4, -41.6, 26.6, -3.2),
    (5.5, 68.3, -47.1, -39.2, 48.7, -9.2),
    (9.0, 74.2, -60.0, -44.4, -34.3, 12.8),
)
CENTRE_DEG = CENTRES_DEG[0]
SINGLE_DELTAS_DEG = ((3, 12.0), (4, 12.0), (5, 20.0), (0, 6.0), (1, 5.0))
PAIR_DELTAS_DEG = ((3, 4, 9.0, 12.0), (4, 5, 9.0, 12.0), (3, 5, 9.0, 12.0))
BOARD_AHEAD_M = 0.40  # the board's centre ahead of the TCP, along the approach
BOARD_THICKNESS_M = 0.01
SOFT_LIMIT_MARGIN_DEG = 3.0
PERIOD_S = 0.01
SPEED_FRACTION = 0.5  # of each joint's limit
GAIN_PER_S = 2.0
DEADBAND = 0.02  # the valves' (fraction of max speed), made up while far from the goal
ARRIVED_RAD = 0.003
REST_S = 0.4  # the feedback's speeds all zero this long: at rest
MOVE_TIMEOUT_S = 60.0
REALTIME_PRIORITY = 10  # the command thread's SCHED_FIFO priority, where allowed
MAX_RECOVERIES = 50  # watchdog stops re-enabled from, at most, before giving up


def board_in_tcp(board: BoardSpec) -> np.ndarray:
    """Where the emulator's harness puts the board in the jaw: its print facing the TCP's
    -z side, its x along the approach, its centre `BOARD_AHEAD_M` ahead of the TCP."""
    width, height = board.size_m
    R = np.diag([1.0, -1.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array([BOARD_AHEAD_M, 0.0, 0.0]) - R @ [width / 2, height / 2, 0.0]
    return T


def candidate_postures(centre_deg: Sequence[float] = CENTRE_DEG) -> list[np.ndarray]:
    """One centre and the small motions about it, rad."""
    centre = np.asarray(centre_deg, float)
    out = [centre]
    for joint, angle in SINGLE_DELTAS_DEG:
        for sign in (-1.0, 1.0):
            q = centre.copy()
            q[joint] += sign * angle
            out.append(q)
    for a, b, angle_a, angle_b in PAIR_DELTAS_DEG:
        for sa, sb in ((1, 1), (-1, 1), (1, -1), (-1, -1)):
            q = centre.copy()
            q[a] += sa * angle_a
            q[b] += sb * angle_b
            out.append(q)
    return [np.radians(q) for q in out]


def posture_groups(centres_deg: Sequence[Sequence[float]] = CENTRES_DEG) -> list[list[np.ndarray]]:
    """Per centre, the centre first and the small motions about it, rad."""
    return [candidate_postures(c) for c in centres_deg]


@dataclass(frozen=True)
class Checked:
    postures: list[np.ndarray]
    refused: list[str]
    """Why each refused posture was left out, in words."""


class PostureCheck:
    """Joint limits and clearance (site and self) of postures with the board held."""

    def __init__(
        self, site: SiteConfig, board: BoardSpec, collision: CollisionConfig | None = None
    ) -> None:
        self.kinematics = ArmKinematics.from_urdf()
        self.config = collision or CollisionConfig()
        # The site as the backend models it (its boxes, bucket, seabed, the resting tool).
        self.model = SiteClearance(site, self.config, self.kinematics).planning
        held = np.eye(4)
        held[:3, 3] = [BOARD_AHEAD_M, 0.0, BOARD_THICKNESS_M / 2]
        width, height = board.size_m
        self.model.attach(
            "box", (width, height, BOARD_THICKNESS_M), held, name="board", touching=GRIP_BODIES
        )

    def within_limits(self, q: np.ndarray) -> str | None:
        margin = np.radians(SOFT_LIMIT_MARGIN_DEG)
        k = self.kinematics
        for j in range(k.n):
            if k.continuous[j]:
                continue
            if not k.lower[j] + margin <= q[j] <= k.upper[j] - margin:
                return (
                    f"joint {j + 1} at {np.degrees(q[j]):.1f} deg is outside its range "
                    f"{np.degrees(k.lower[j]):.0f}..{np.degrees(k.upper[j]):.0f} deg less "
                    f"{SOFT_LIMIT_MARGIN_DEG:g} deg"
                )
        return None

    def path_clear(self, start: np.ndarray, goal: np.ndarray) -> str | None:
        rows = np.array([start, goal])
        verdict = self.model.check_path(
            rows,
            np.array([0.0, 1.0]),
            self.config.min_clearance_mm / 1000,
            self_clearance_m=self.config.self_clearance_mm / 1000,
        )
        if verdict.ok:
            return None
        return (
            f"{verdict.body} would come within {verdict.clearance_mm:.0f} mm of {verdict.other} "
            f"(at least {self.config.min_clearance_mm:g} mm, arm to arm "
            f"{self.config.self_clearance_mm:g} mm)"
        )

    def check(self, postures: Sequence[np.ndarray]) -> Checked:
        centre, kept, refused = postures[0], [], []
        for i, q in enumerate(postures):
            why = self.within_limits(q) or (None if i == 0 else self.path_clear(centre, q))
            if why is None:
                kept.append(q)
            else:
                refused.append(f"posture {i} {np.degrees(q).round(1).tolist()}: {why}")
        return Checked(kept, refused)


class ArmDriver:
    """Joint velocity frames at 100 Hz toward a goal, from a thread of its own."""

    def __init__(self, client: UW3Client) -> None:
        self.client = client
        self.kinematics = ArmKinematics.from_urdf()
        self.max_speed = self.kinematics.velocity_limits * SPEED_FRACTION
        self.goal: np.ndarray | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._error: str | None = None
        self.recoveries = 0
        """Watchdog stops (late commands on a loaded machine) the driver re-enabled from."""
        self._thread = threading.Thread(target=self._run, daemon=True, name="calibrate-arm")

    def start(self) -> None:
        if not self.client.enable(timeout=5.0):
            raise RuntimeError(
                "the controller did not enable (is the arm e-stopped or faulted? "
                f"state {self.client.status.state.name if self.client.status else 'unknown'})"
            )
        self._thread.start()

    def stop(self) -> None:
        """Stop commanding and disable the controller (the arm holds where it is)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.client.request(Request.DISABLE)

    def positions(self) -> np.ndarray | None:
        with self._lock:
            feedback = self.client.get(JointPositions)
        return None if feedback is None else np.array(feedback.positions, float)

    def speeds(self) -> np.ndarray | None:
        with self._lock:
            feedback = self.client.get(JointVelocities)
        return None if feedback is None else np.array(feedback.velocities, float)

    def move_to(self, goal: np.ndarray, timeout_s: float = MOVE_TIMEOUT_S) -> np.ndarray:
        """Drive to ``goal`` (rad) and wait until at rest; the joint feedback there."""
        self.goal = np.asarray(goal, float)
        deadline = time.monotonic() + timeout_s
        rest_since = None
        while time.monotonic() < deadline:
            time.sleep(0.02)
            if self._error:
                raise RuntimeError(self._error)
            q, v = self.positions(), self.speeds()
            if q is None or v is None:
                continue
            arrived = np.all(np.abs(_error(self.goal, q, self.kinematics)) < ARRIVED_RAD)
            still = arrived and np.all(v == 0.0)
            rest_since = (rest_since or time.monotonic()) if still else None
            if rest_since is not None and time.monotonic() - rest_since >= REST_S:
                return self.positions()
        raise RuntimeError(
            f"the arm did not reach {np.degrees(self.goal).round(1).tolist()} deg within "
            f"{timeout_s:g} s (at {np.degrees(self.positions()).round(1).tolist()} deg)"
        )

    def _run(self) -> None:
        # On a loaded machine an ordinary thread is late by up to the watchdog's 100 ms.
        timing.go_realtime(REALTIME_PRIORITY, "the calibration's arm commands")
        next_at = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                self.client.poll(0.0)
                status = self.client.status
                q = self.client.get(JointPositions)
            state = None if status is None else status.state
            if state == ControllerState.WATCHDOG and self.recoveries < MAX_RECOVERIES:
                # Commands came late and the controller stopped the arm, as it should;
                # the views are taken at rest, so going on from there loses nothing.
                self.recoveries += 1
                with self._lock:
                    self.client.request(Request.RESET)
                    self.client.request(Request.ENABLE)
            elif state not in (None, ControllerState.ENABLED, ControllerState.DISABLED):
                self._error = f"the controller left ENABLED: {state.name}"
            command = (0.0,) * self.kinematics.n
            if q is not None and self.goal is not None and not self._error:
                command = tuple(self._velocity(np.array(q.positions, float)))
            with self._lock:
                self.client.command(MotionCommand(command))
            next_at = max(next_at + PERIOD_S, time.monotonic() - PERIOD_S)
            time.sleep(max(0.0, next_at - time.monotonic()))

    def _velocity(self, q: np.ndarray) -> np.ndarray:
        e = _error(self.goal, q, self.kinematics)
        if np.all(np.abs(e) < ARRIVED_RAD):
            return np.zeros_like(e)
        # One scale for all joints keeps the motion on the straight line the check cleared.
        scale = min(GAIN_PER_S, *(self.max_speed[j] / abs(e[j]) for j in range(len(e)) if e[j]))
        v = scale * e
        far = np.abs(e) >= ARRIVED_RAD
        v[far] += np.sign(e[far]) * DEADBAND * self.kinematics.velocity_limits[far]
        return np.clip(v, -self.max_speed, self.max_speed)


def _error(goal: np.ndarray, q: np.ndarray, kinematics: ArmKinematics) -> np.ndarray:
    e = goal - q
    wrap = kinematics.continuous
    e[wrap] = (e[wrap] + np.pi) % (2 * np.pi) - np.pi
    return e
