"""`World.step_arm` leaves the TCP pose out while the jaw cannot reach the handle: the
bound it relies on, and that it steps the world exactly as `step` with the TCP frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.ik import WdlsSolver
from backend.kinematics import ArmKinematics
from emulator.config import EmulatorConfig
from emulator.gripper import Actuator
from emulator.world import geometry as geo
from emulator.world import tasks
from emulator.world.world import World
from protocol.messages import ValveCommand

from .conftest import (
    INTERNAL_PERIOD_S,
    JAW_MAX_M,
    JAW_SPEED_M_S,
    TOOL_STROKE_S,
    WORLD_PERIOD_S,
    moved,
)

Q_SEED = np.radians(EmulatorConfig().initial_positions_deg)  # the emulator's boot posture
OPEN, CLOSE, STOP = ValveCommand.OPEN, ValveCommand.CLOSE, ValveCommand.STOP


def test_the_tcp_moves_no_farther_than_its_shift_bound(robot):
    tcp = geo.LinkPose(robot, "tcp")
    rng = np.random.default_rng(3)
    lower = np.array([max(j.lower, -math.pi) for j in robot.arm_joints])
    upper = np.array([min(j.upper, math.pi) for j in robot.arm_joints])
    for scale in (1e-4, 1e-2, 0.3, 3.0):
        for _ in range(200):
            before = rng.uniform(lower, upper)
            after = before + rng.normal(0.0, scale, 6)
            moved_m = np.linalg.norm(tcp(after, 0.0)[:3, 3] - tcp(before, 0.01)[:3, 3])
            assert moved_m <= tcp.shift_bound_m(before.tolist(), after.tolist()) + 1e-12


class _Twin:
    """One world stepped the way the node does (actuators at 1 kHz, the world at 100 Hz),
    by joint angles or by the TCP frame."""

    def __init__(self, scene, robot, by_joints: bool) -> None:
        self.world = World(scene, robot)
        self.by_joints = by_joints
        self.jaw = Actuator(0.0, JAW_MAX_M, JAW_SPEED_M_S)
        self.tool = Actuator(1.0, 1.0, 1.0 / TOOL_STROKE_S)
        self.tcp_poses = 0
        pose = self.world.tcp_frame

        def counted(*args):
            self.tcp_poses += 1
            return pose(*args)

        self.world.tcp_frame = counted

    def step(self, time_s: float, q: np.ndarray, jaw: ValveCommand, tool: ValveCommand) -> None:
        self.jaw.command, self.tool.command = jaw, tool
        self.jaw.block_at = self.world.jaw_block_at()
        self.tool.block_at = self.world.tool_block_at()
        for _ in range(round(WORLD_PERIOD_S / INTERNAL_PERIOD_S)):
            self.jaw.step(INTERNAL_PERIOD_S)
            self.tool.step(INTERNAL_PERIOD_S)
        w = self.world
        args = (self.jaw.opening, jaw == CLOSE, self.tool.opening, tool == CLOSE)
        if self.by_joints:
            w.step_arm(time_s, q.tolist(), *args)
        else:
            w.step(time_s, {"tcp": w.tcp_frame(q, self.jaw.opening / 2)}, *args)

    def state(self) -> tuple:
        """The grasps' state; contact is `step_arm`'s alone (`step` knows only the TCP)."""
        w = self.world
        events = [(e.time_s, e.kind, e.detail) for e in w.events if "contact" not in e.kind]
        return events, w.tool_pose.tobytes(), w.jaw_block_at(), w.tool_block_at(), w.seized


def _legs(q_grasp: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float, ValveCommand]]:
    """(from, to, seconds, jaw command): open on the way in, close on the handle, carry
    it up and back, let go, and leave; the wrist turning meanwhile."""
    roll = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.4])
    above = q_grasp + np.array([0.0, -0.15, 0.1, 0.0, 0.0, 0.0])
    return [
        (Q_SEED, Q_SEED + roll, 2.0, STOP),
        (Q_SEED + roll, q_grasp, 4.0, OPEN),
        (q_grasp, q_grasp, 2.0, CLOSE),
        (q_grasp, above, 2.0, CLOSE),
        (above, above, 0.5, OPEN),
        (above, Q_SEED, 3.0, OPEN),
        (Q_SEED, Q_SEED + roll, 1.0, CLOSE),
    ]


@pytest.mark.parametrize("nudge", [None, (0.012, 0.0, 0.0), (0.0, 0.03, 0.0)])
def test_stepping_by_joint_angles_is_stepping_by_the_tcp_frame(scene, robot, nudge):
    """Seize, carry, release, a placed tool and a reset: the same events, tool poses and
    blocks at every step, with far fewer TCP poses computed."""
    goal = tasks.handle_grasp_pose(scene)
    if nudge is not None:  # near the position tolerance, or beyond it
        goal = moved(goal, nudge)
    result = WdlsSolver(ArmKinematics.from_urdf()).solve(goal, Q_SEED)
    assert result.success, result.reason
    twins = [_Twin(scene, robot, by_joints) for by_joints in (False, True)]
    time_s = 0.0
    for round_ in range(2):
        for start, end, seconds, jaw in _legs(np.asarray(result.q)):
            steps = round(seconds / WORLD_PERIOD_S)
            for k in range(1, steps + 1):
                time_s = round(time_s + WORLD_PERIOD_S, 9)
                q = start + (end - start) * k / steps
                for twin in twins:
                    twin.step(time_s, q, jaw, STOP)
                assert twins[0].state() == twins[1].state(), f"round {round_}, {time_s} s"
        for twin in twins:  # the harness moves the tool while nothing holds it
            if round_ == 0:
                twin.world.place("tool", moved(twin.world.tool_pose, (0.0, 0.0, 0.002)))
            else:
                twin.world.reset()
    slow, fast = twins
    if nudge is None:
        assert slow.world.events and any(e.kind == "tool_seized" for e in slow.world.events)
    assert fast.tcp_poses < slow.tcp_poses / 2


def test_a_tool_placed_into_the_still_open_jaw_is_seized_as_by_the_tcp_frame(scene, robot):
    """The arm never moves, the tool comes to it: its new pose is what counts."""
    twins = [_Twin(scene, robot, by_joints) for by_joints in (False, True)]
    tcp = geo.LinkPose(robot, "tcp")(Q_SEED, 0.0)
    time_s = 0.0
    for jaw, seconds in ((OPEN, 1.5), (None, 0.0), (CLOSE, 1.5)):
        if jaw is None:
            for twin in twins:
                twin.world.place("tool", tcp @ tasks.canonical_tool_in_tcp(scene))
            continue
        for _ in range(round(seconds / WORLD_PERIOD_S)):
            time_s = round(time_s + WORLD_PERIOD_S, 9)
            for twin in twins:
                twin.step(time_s, Q_SEED, jaw, STOP)
            assert twins[0].state() == twins[1].state(), f"{time_s} s"
    assert twins[1].world.seized
