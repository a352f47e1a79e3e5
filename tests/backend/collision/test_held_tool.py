"""A held solid rides on the TCP, is not measured against what holds it, and stays where it
is released."""

import numpy as np
import pytest

from backend.collision import GRIP_BODIES, CollisionModel
from emulator.world.geometry import translation

from .conftest import Q_BOOT, Thing, random_postures
from .oracle import BruteForce

TOOL = ("box", (0.05, 0.05, 0.3))
# The tool body hangs out of the jaw along the approach (TCP x), its handle in the jaw.
T_TCP_TOOL = translation([0.1, 0.0, 0.0]) @ np.array(
    [[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1]], dtype=float
)
COAL_EPS_M = 1e-6


@pytest.fixture
def holding(robot, kin):
    model = CollisionModel([], robot=robot, kinematics=kin)
    model.attach(*TOOL, T_TCP_TOOL)
    return model


def test_the_held_solid_moves_with_the_tcp(holding, robot, kin):
    oracle = BruteForce(robot, [], held=("tool", *TOOL, T_TCP_TOOL))
    rng = np.random.default_rng(5)
    for q in random_postures(kin, rng, 20):
        expected = oracle.poses(q, 0.02)["tool"]
        np.testing.assert_allclose(holding.body_poses(q, 0.02)["tool"], expected, atol=1e-12)
        np.testing.assert_allclose(expected, kin.fk(q) @ T_TCP_TOOL, atol=1e-12)


def test_a_box_beyond_the_tool_end_is_measured_from_the_tool(holding, kin):
    tool_pose = kin.fk(Q_BOOT) @ T_TCP_TOOL
    gap = 0.03  # past the tool's far end (its local +z face), along its axis
    shelf_pose = tool_pose @ translation([0.0, 0.0, 0.15 + gap + 0.05])
    holding.add_obstacle(Thing("shelf", "box", (0.1, 0.1, 0.1), shelf_pose))
    nearest = holding.clearance(Q_BOOT, 0.0)
    assert (nearest.body, nearest.other) == ("tool", "shelf")
    assert nearest.distance_m == pytest.approx(gap, abs=COAL_EPS_M)


def test_the_held_solid_is_not_measured_against_what_holds_it(holding):
    assert holding.held == "tool"
    partners = {b if o == "tool" else o for b, o in holding.pairs if "tool" in (b, o)}
    assert not partners & set(GRIP_BODIES)
    assert {"forearm_link", "upper_arm_link", "base_link"} <= partners


def test_released_it_is_an_obstacle_where_asked(holding, robot, kin):
    place = translation([1.3, -0.2, -0.6])
    released = holding.release(place)
    assert holding.held is None
    assert "tool" not in holding.bodies and "tool" in holding.obstacles
    assert ("jaw_left_finger", "tool") in holding.pairs
    oracle = BruteForce(robot, [released])
    rng = np.random.default_rng(6)
    for q in random_postures(kin, rng, 50):
        modelled = {(p.body, p.other): p.distance_m for p in holding.pairs_within(q, 0.0, 10.0)}
        poses = oracle.poses(q, 0.0)
        brute = oracle.pair_distance("jaw_left_finger", "tool", poses)
        assert brute >= modelled["jaw_left_finger", "tool"] - COAL_EPS_M
        assert brute <= max(modelled["jaw_left_finger", "tool"], 0.0) + oracle.resolution_m


def test_holding_an_obstacle_takes_it_out_of_the_scene(robot, kin):
    model = CollisionModel([Thing("tool", "box", (0.05, 0.05, 0.3), translation([1, 0, -1]))])
    model.attach(*TOOL, T_TCP_TOOL)
    assert model.obstacles == () and model.held == "tool"
    with pytest.raises(ValueError, match="already holding"):
        model.attach(*TOOL, T_TCP_TOOL)
