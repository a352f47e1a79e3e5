"""A joint driven into a solid stops at the contact, as on a hard stop, and may back out:
the whole node (commands over CAN, the plant, the world's 100 Hz step) on a fake clock,
judged from its truth and, for the depth, by sampling the drawn solids (no coal)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from emulator.world import geometry as geo
from emulator.world.contact import CONTACT_TOLERANCE_M
from emulator.world.meshes import scene_primitives
from emulator.world.solids import ArmChain, arm_solids
from protocol.messages import MotionCommand

from .world.surfaces import Sampled

WORLD_STEP_S = 0.01
SPACING_M = 0.002
FINGER = "jaw_right_finger"  # the wrist rolled a quarter turn: this one is the lower


@dataclass(frozen=True)
class Case:
    posture_deg: tuple[float, ...]
    joint: int  # 0-based
    speed_rad_s: float
    solid: str  # the drawn name of what it runs into


# Folded back over the ROV: pitching the wrist up (joint 4 positive) brings the lower
# finger onto the ROV frame's front face, about 16 deg on; at the wrist's top speed
# (0.436 rad/s in the URDF) too.
ONTO_THE_ROV = Case((0.0, -25.0, -130.0, -60.0, 0.0, 90.0), 3, 0.2, "frame")
ONTO_THE_ROV_FAST = Case(ONTO_THE_ROV.posture_deg, 3, 0.43, "frame")
# Stretched out and pitched down at the shoulder's top speed: the finger meets the seabed
# head on, 5 mm a world step, and sinks in a little before the step that finds it.
INTO_THE_SEABED = Case((0.0, 40.0, -10.0, 10.0, 0.0, 90.0), 1, 0.26, "seabed")
CASES = {"rov": ONTO_THE_ROV, "rov, fast": ONTO_THE_ROV_FAST, "seabed": INTO_THE_SEABED}


def drive(case: Case, sign: float = 1.0) -> MotionCommand:
    velocities = [0.0] * 6
    velocities[case.joint] = sign * case.speed_rad_s
    return MotionCommand(tuple(velocities))


def drawn_solids(node) -> dict:
    """The solids as the world draws them now, by their drawn names."""
    world, scene = node.world, node.config.scene
    frames = geo.arm_link_frames(world.robot, node.plant.q, node.jaw.opening / 2)
    return {
        p.name: p
        for p in scene_primitives(scene, world.robot, frames, world.tool_pose, node.tool.opening)
    }


def sampled_finger(drawn: dict, finger: str = FINGER) -> Sampled:
    return Sampled.of(next(p for n, p in drawn.items() if finger in n), SPACING_M)


def depth_of_the_finger(node, solid: str) -> float:
    """How deep the drawn finger reaches into the drawn solid, by its samples, m."""
    drawn = drawn_solids(node)
    finger = sampled_finger(drawn)
    if drawn[solid].shape == "plane":
        return max(0.0, float(drawn[solid].pose[2, 3] - finger.points[:, 2].min()))
    return Sampled.of(drawn[solid], SPACING_M).depth_inside(finger.points)


def step_travel_m(node, case: Case) -> float:
    """At most how far any point of the finger moves in one world step at the speed."""
    finger = next(s for s in arm_solids(node.robot) if s.name == FINGER)
    lever = ArmChain(node.robot).sweep_radii(finger.link, finger.reach_m)[case.joint]
    return case.speed_rad_s * WORLD_STEP_S * lever


def start(make_harness, case: Case):
    harness = make_harness(initial_positions_deg=list(case.posture_deg))
    harness.enable()
    return harness


@pytest.mark.parametrize("name", CASES)
def test_a_joint_driven_into_a_solid_stops_at_the_contact_and_backs_out(make_harness, name):
    case = CASES[name]
    h = start(make_harness, case)
    node, j = h.node, case.joint
    assert node.truth()["world"]["contacts_begun"] == 0
    h.run(2.5, command=drive(case))
    world = node.truth()["world"]
    assert world["contacts_begun"] == 1, world["contacts"]
    (contact,) = world["contacts"]
    assert contact["bodies"][0] == FINGER and f"J{j + 1}+" in contact["blocks"]
    began = [e for e in world["events"] if e["kind"] == "contact_began"]
    assert [e["detail"]["bodies"] for e in began] == [contact["bodies"]]
    # Stopped where it touched, and held there while the command keeps pushing.
    stopped_at = h.q[j]
    assert h.v[j] == 0.0
    h.run(0.5, command=drive(case))
    assert h.q[j] == stopped_at and h.v[j] == 0.0
    assert node.world.contacts_begun == 1
    # No deeper than the tolerance plus one world step's travel of the finger.
    assert depth_of_the_finger(node, case.solid) <= CONTACT_TOLERANCE_M + step_travel_m(node, case)
    # The controller flags the blocked direction as it flags a hard stop.
    assert h.client.status.at_max[j] and not h.client.status.at_min[j]
    # Backing out is free; the contact ends, still counted once.
    h.run(1.0, command=drive(case, -1.0))
    assert h.q[j] < stopped_at - 0.1
    world = node.truth()["world"]
    assert world["contacts"] == [] and world["contacts_begun"] == 1
    assert world["events"][-1]["kind"] == "contact_ended"
    assert node.plant.contact_upper[j] == np.inf
    assert not h.client.status.at_max[j]


def test_driving_in_again_is_another_contact_and_a_reset_clears_the_count(make_harness):
    h = start(make_harness, ONTO_THE_ROV)
    node = h.node
    for sign in (1.0, -1.0, 1.0):
        h.run(2.0, command=drive(ONTO_THE_ROV, sign))
    assert node.world.contacts_begun == 2 and len(node.world.contacts) == 1
    node.reset_scene()
    world = node.truth()["world"]
    assert world["contacts_begun"] == 0 and world["contacts"] == []
    assert world["events"][-2]["kind"] == "contact_ended"
    assert world["events"][-2]["detail"]["reason"] == "scene reset"
    # Still pressed against the frame: found again at the next world step.
    h.run(0.05, command=drive(ONTO_THE_ROV))
    assert node.world.contacts_begun == 1
