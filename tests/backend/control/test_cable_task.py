"""The cable gripping task can physically succeed: the backend's loop drives the emulated
arm (fake clock, one process) to seize the tool by its handle and close it on the cable,
judged by the emulator's world model, without touching anything it is not meant to."""

from __future__ import annotations

import numpy as np

from backend.assist import Target
from backend.control.supervisor import Activity, Mode
from emulator.world.tasks import cable_grip_tcp_pose, handle_grasp_pose
from protocol.messages import ValveCommand
from rig.scenario.model import OperatorPostures

STAND_OFF_M = 0.15
# Where an operator parks the arm: the scripted operator's postures of the default scene.
POSTURES = OperatorPostures()
READY_DEG = POSTURES.ready_posture_deg
CARRY_DEG = POSTURES.carry_posture_deg


def backed_off(pose: np.ndarray, distance: float) -> np.ndarray:
    out = pose.copy()
    out[:3, 3] -= distance * pose[:3, 0]
    return out


def move_to(loop, goal: np.ndarray) -> None:
    backend = loop.backend
    plan = backend.plan(Target(None, backend.supervisor.holding_tool, 0.0, goal))
    backend.go()
    assert loop.run(plan.duration_s + 10, lambda lp: lp.backend.activity == Activity.HOLD)
    assert backend.fault is None, backend.fault


def valve(loop, jaw=ValveCommand.STOP, tool=ValveCommand.STOP, seconds=2.5) -> None:
    backend = loop.backend
    backend.set_mode(Mode.TELEOP)
    for _ in range(round(seconds / 0.05)):
        backend.teleop((0.0,) * 6, jaw=jaw, tool=tool)
        loop.run(0.05)
    loop.run(0.5)
    backend.set_mode(Mode.ASSIST)


def test_seize_the_tool_and_grip_the_cable(loop):
    world, scene = loop.node.world, loop.node.config.scene
    loop.enable()
    valve(loop, jaw=ValveCommand.OPEN)
    loop.backend.set_mode(Mode.ASSIST)
    move_to(loop, loop.backend.kinematics.fk(np.radians(READY_DEG)))
    grasp = handle_grasp_pose(scene)
    move_to(loop, backed_off(grasp, STAND_OFF_M))
    move_to(loop, grasp)
    valve(loop, jaw=ValveCommand.CLOSE)
    assert world.seized, world.truth()["events"]
    loop.backend.set_tool_possession(True)
    move_to(loop, loop.backend.kinematics.fk(np.radians(CARRY_DEG)))  # out of the bucket
    cable = cable_grip_tcp_pose(scene, 2)
    move_to(loop, backed_off(cable, STAND_OFF_M))
    move_to(loop, cable)
    valve(loop, tool=ValveCommand.CLOSE)
    assert world.cable_gripped, world.truth()["events"]
    truth = world.truth()
    kinds = [e["kind"] for e in truth["events"]]
    for kind in ("jaw_opened", "jaw_closed", "tool_seized", "tool_closed", "cable_gripped"):
        assert kind in kinds
    assert truth["contacts_begun"] == 0, [e for e in truth["events"] if "contact" in e["kind"]]
