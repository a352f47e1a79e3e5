"""What the renderer draws: the right solids, the arm at the URDF's visual poses, the tool's
fingers at their opening, and a scene state that survives pickling and JSON."""

from __future__ import annotations

import itertools
import json
import pickle

import numpy as np
import pytest

from emulator.world import geometry as geo
from emulator.world import tasks
from emulator.world.meshes import (
    FixedSolids,
    Primitive,
    SceneState,
    primitives_for,
    scene_primitives,
)
from protocol.urdf import link_poses

Q = (0.3, 0.5, -0.9, 0.4, -0.2, 1.1)  # rad, an arbitrary posture
JAW_M = 0.02  # each finger's travel
TOOL_OPENING = 0.5
POSE_TOL = 1e-12
DISTINCT_RGB = 0.2  # colours told apart: at least this far apart in RGB


@pytest.fixture(scope="module")
def frames(robot):
    names = [j.name for j in robot.arm_joints]
    return link_poses(robot, {**dict(zip(names, Q, strict=True)), "jaw": JAW_M})


@pytest.fixture(scope="module")
def drawn(scene, robot, frames) -> dict[str, Primitive]:
    tool = tasks.cable_grip_tool_pose(scene, 2)
    parts = scene_primitives(scene, robot, frames, tool, TOOL_OPENING)
    by_name = {p.name: p for p in parts}
    assert len(by_name) == len(parts)  # names are unique
    return by_name


def test_every_solid_is_drawn(scene, robot, drawn):
    names = list(drawn)
    counts = {
        "seabed": 1,
        "bucket_": 5,  # floor and four walls
        "tool_": 5,  # body, handle, yoke, two fingers
        "cable_": len(scene.cable.points_m) - 1,
        "arm_": len(robot.visuals),
    }
    for prefix, count in counts.items():
        assert sum(n.startswith(prefix) for n in names) == count, prefix
    assert all(box.name in drawn for box in scene.rov)
    assert len(names) == sum(counts.values()) + len(scene.rov)
    assert drawn["seabed"].shape == "plane" and drawn["seabed"].pose[2, 3] == scene.seabed_z_m


def test_forearm_sits_at_its_urdf_visual_pose(drawn, frames):
    """By hand from uw3.urdf: the forearm cylinder's centre is 0.35 m along the link's x,
    its axis (local z) along the link's x (rpy 0, pi/2, 0), radius 0.065, length 0.7."""
    forearm = next(p for n, p in drawn.items() if n.startswith("arm_forearm_link"))
    link = frames["forearm_link"]
    np.testing.assert_allclose(forearm.pose[:3, 3], link[:3, 3] + 0.35 * link[:3, 0], atol=1e-12)
    np.testing.assert_allclose(forearm.pose[:3, 2], link[:3, 0], atol=1e-6)
    assert forearm.shape == "cylinder" and forearm.size == (0.065, 0.7)


def test_jaw_fingers_sit_at_their_travel(drawn, frames):
    """By hand: each finger box is 0.10 m beyond the roll flange and its centre 0.01 m
    outside the finger's travel along the flange's y."""
    roll = frames["wrist_roll_link"]
    for link, sign in (("jaw_left_finger", 1.0), ("jaw_right_finger", -1.0)):
        finger = next(p for n, p in drawn.items() if n.startswith(f"arm_{link}"))
        expected = roll[:3, 3] + 0.10 * roll[:3, 0] + sign * (JAW_M + 0.01) * roll[:3, 1]
        np.testing.assert_allclose(finger.pose[:3, 3], expected, atol=1e-12)
        assert finger.rgb == pytest.approx((0.55, 0.57, 0.60))


def test_tool_fingers_sit_at_the_tool_opening(scene, drawn):
    a, b = drawn["tool_finger_a"], drawn["tool_finger_b"]
    gap_m = geo.tool_gap_m(scene.tool, TOOL_OPENING)
    assert gap_m == pytest.approx((10 + TOOL_OPENING * 110) / 1000)
    centres = b.pose[:3, 3] - a.pose[:3, 3]
    assert np.linalg.norm(centres) == pytest.approx(gap_m + scene.tool.jaws.finger_thickness_m)
    tool = tasks.cable_grip_tool_pose(scene, 2)
    _, travel = geo.tool_grip(scene.tool, tool)
    assert abs(np.dot(geo.unit(centres), travel)) == pytest.approx(1.0)
    mid = (a.pose[:3, 3] + b.pose[:3, 3]) / 2
    grip_to_mid = scene.tool.jaws.finger_length_m / 2 - scene.tool.jaws.tip_beyond_m
    centre, _ = geo.tool_grip(scene.tool, tool)
    np.testing.assert_allclose(mid, centre + grip_to_mid * tool[:3, 2], atol=1e-12)


def test_colours_tell_the_parts_apart(scene, drawn):
    rgb = {
        "arm": next(p.rgb for n, p in drawn.items() if n.startswith("arm_forearm")),
        "jaw": next(p.rgb for n, p in drawn.items() if n.startswith("arm_jaw")),
        "handle": drawn["tool_handle"].rgb,
        "tool fingers": drawn["tool_finger_a"].rgb,
        "cable": drawn["cable_0"].rgb,
        "seabed": drawn["seabed"].rgb,
        "ROV frame": drawn["frame"].rgb,
        "bucket": drawn["bucket_floor"].rgb,
    }
    for (a, ca), (b, cb) in itertools.combinations(rgb.items(), 2):
        assert np.linalg.norm(np.subtract(ca, cb)) > DISTINCT_RGB, (a, b)


def test_primitive_poses_are_read_only(drawn):
    with pytest.raises(ValueError):
        drawn["tool_handle"].pose[0, 3] = 1.0


def _state(scene) -> SceneState:
    return SceneState(12.5, Q, JAW_M, TOOL_OPENING, geo.initial_tool_pose(scene))


def test_scene_state_round_trips_through_pickle_and_json(scene):
    state = _state(scene)
    assert pickle.loads(pickle.dumps(state)) == state
    assert SceneState.from_dict(json.loads(json.dumps(state.to_dict()))) == state
    np.testing.assert_array_equal(state.tool_matrix(), geo.initial_tool_pose(scene))


def test_scene_state_refuses_malformed_input(scene):
    with pytest.raises(ValueError, match="6 angles"):
        SceneState(0.0, Q[:5], JAW_M, TOOL_OPENING, np.eye(4))
    with pytest.raises(ValueError, match="4x4"):
        SceneState(0.0, Q, JAW_M, TOOL_OPENING, np.eye(3))
    with pytest.raises(ValueError, match="lacks tool_pose"):
        SceneState.from_dict({k: v for k, v in _state(scene).to_dict().items() if k != "tool_pose"})


def test_primitives_for_a_state_match_scene_primitives(scene, robot, frames):
    state = _state(scene)
    expected = scene_primitives(scene, robot, frames, state.tool_matrix(), TOOL_OPENING)
    for fixed in (None, FixedSolids.of(scene)):  # built for the call, or kept
        actual = primitives_for(scene, robot, state, fixed)
        assert [p.name for p in actual] == [p.name for p in expected]
        for a, e in zip(actual, expected, strict=True):
            np.testing.assert_allclose(a.pose, e.pose, atol=POSE_TOL)
            assert a.size == e.size and a.rgb == e.rgb and a.shape == e.shape
