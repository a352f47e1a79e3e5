"""Obstacles: any object with the four attributes, checked on the way in."""

import numpy as np
import pytest

from backend.collision import CollisionModel, Obstacle
from emulator.world.geometry import translation

from .conftest import Q_BOOT, Thing, default_scene


def test_the_emulators_primitives_and_plain_objects_are_obstacles(robot, kin):
    things = [*default_scene(), Thing("crate", "box", (0.3, 0.3, 0.3), translation([1, 0, -1]))]
    assert all(isinstance(t, Obstacle) for t in things)
    model = CollisionModel(things, robot=robot, kinematics=kin)
    assert set(model.obstacles) == {t.name for t in things}


def test_obstacles_come_and_go(robot, kin):
    model = CollisionModel([], robot=robot, kinematics=kin)
    near = Thing("near", "sphere", (0.05,), kin.fk(Q_BOOT) @ translation([0.08, 0.0, 0.0]))
    model.add_obstacle(near)
    assert model.clearance(Q_BOOT, 0.0).other == "near"
    model.remove_obstacle("near")
    assert model.obstacles == ()
    with pytest.raises(KeyError):
        model.remove_obstacle("near")


@pytest.mark.parametrize(
    ("thing", "message"),
    [
        (Thing("cone", "cone", (0.1, 0.2), np.eye(4)), "shape"),
        (Thing("flat", "box", (0.1, 0.0, 0.2), np.eye(4)), "sizes > 0"),
        (Thing("skew", "box", (0.1, 0.1, 0.1), np.diag([1.0, 2.0, 1.0, 1.0])), "rigid"),
        (Thing("upper_arm_link", "box", (0.1, 0.1, 0.1), np.eye(4)), "taken"),
    ],
    ids=["unknown shape", "zero size", "scaled pose", "an arm solid's name"],
)
def test_what_the_model_cannot_use_is_refused(thing, message, robot, kin):
    with pytest.raises(ValueError, match=message):
        CollisionModel([thing], robot=robot, kinematics=kin)


def test_an_overlap_reads_as_the_negative_depth(robot, kin):
    """A wall 10 mm into the fingertips (they reach 8 mm beyond the TCP, 3 mm margin
    included) reads -10 mm: the depth coal would have to push it out by."""
    tcp = kin.fk(Q_BOOT)
    wall = Thing("wall", "box", (0.2, 0.5, 0.5), tcp @ translation([0.098, 0.0, 0.0]))
    model = CollisionModel([wall], robot=robot, kinematics=kin)
    nearest = model.clearance(Q_BOOT, 0.02)
    assert nearest.body in ("jaw_left_finger", "jaw_right_finger") and nearest.other == "wall"
    assert nearest.distance_m == pytest.approx(-0.01, abs=1e-6)
