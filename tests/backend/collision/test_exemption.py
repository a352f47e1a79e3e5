"""The object being approached is exempt from the clearance only near its grasp point."""

import numpy as np
import pytest

from backend.collision import CollisionModel, Exemption
from emulator.world.geometry import translation

from .conftest import Q_BOOT, Thing

HANDLE_LENGTH_M = 0.4
RADIUS_M = 0.06
MARGIN_M = 0.03


@pytest.fixture
def approach(robot, kin):
    """A bar across the jaw's opening, just beyond the fingertips at the boot posture,
    and a path that comes to it from 0.1 rad of shoulder pitch back."""
    tcp = kin.fk(Q_BOOT)
    handle_pose = tcp @ translation([0.03, 0.0, 0.0])
    handle = Thing("handle", "box", (0.02, HANDLE_LENGTH_M, 0.02), handle_pose)
    model = CollisionModel([handle], robot=robot, kinematics=kin)
    start = Q_BOOT + np.array([0.0, -0.1, 0.0, 0.0, 0.0, 0.0])
    q_rows = np.linspace(start, Q_BOOT, 30)
    return model, handle_pose[:3, 3], handle_pose[:3, 1], q_rows, np.linspace(0.0, 3.0, 30)


def test_near_the_grasp_the_object_is_ignored(approach):
    model, grasp, _, _, _ = approach
    nearest = model.clearance(Q_BOOT, 0.02)
    assert nearest.other == "handle" and nearest.distance_m < MARGIN_M
    exempt = model.clearance(Q_BOOT, 0.02, Exemption.near("handle", grasp, RADIUS_M))
    assert exempt.other != "handle"


def test_far_from_its_point_the_object_still_counts(approach):
    model, grasp, along, _, _ = approach
    elsewhere = Exemption.near(["handle"], grasp + 0.18 * along, RADIUS_M)
    nearest = model.clearance(Q_BOOT, 0.02, elsewhere)
    assert nearest.other == "handle" and nearest.distance_m < MARGIN_M


def test_the_path_check_lets_the_jaw_reach_the_grasp_only(approach):
    model, grasp, along, q_rows, times = approach
    args = (q_rows, times, MARGIN_M, 0.02)
    assert not model.check_path(*args, self_clearance_m=0.02).ok
    near = Exemption.near("handle", grasp, RADIUS_M)
    assert model.check_path(*args, self_clearance_m=0.02, exemption=near).ok
    far = Exemption.near("handle", grasp + 0.18 * along, RADIUS_M)
    refused = model.check_path(*args, self_clearance_m=0.02, exemption=far)
    assert not refused.ok and refused.other == "handle"


def test_an_exemption_names_obstacles_and_a_ball():
    exemption = Exemption.near(["a", "b"], [1.0, 0.0, 0.0], 0.1)
    assert exemption.ignores("a", np.array([1.05, 0.0, 0.0]))
    assert not exemption.ignores("a", np.array([1.2, 0.0, 0.0]))
    assert not exemption.ignores("c", np.array([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError):
        Exemption.near("a", [0.0, 0.0, 0.0], -1.0)
