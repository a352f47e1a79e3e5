"""The URDF's collision solids: every drawn link has one, each encloses its link's visual,
and none is more than a few millimetres larger."""

import numpy as np
import pytest

from protocol.urdf import load_robot, origin_matrix

from ..solid_oracles import distance_to, inside, surface_points, to_base, to_frame

ROBOT = load_robot()
SPACING_M = 0.004
INSIDE_TOLERANCE_M = 1e-9
FACE_MARGIN_M = 0.003  # "a few mm": the URDF grows each face of a visual by 3 mm ...
MAX_MARGIN_M = FACE_MARGIN_M * 3**0.5  # ... so a box's corner ends up sqrt(3) x that away
FINGERS = ("jaw_left_finger", "jaw_right_finger")


def collisions_of(link):
    return [c for c in ROBOT.collisions if c.link == link]


def test_every_link_with_a_visual_has_a_collision():
    drawn = {v.link for v in ROBOT.visuals}
    assert set(FINGERS) <= drawn
    assert drawn == {c.link for c in ROBOT.collisions}


def test_collision_shapes_are_the_simple_urdf_ones():
    assert {c.shape for c in ROBOT.collisions} <= {"box", "cylinder", "sphere"}


@pytest.mark.parametrize("visual", ROBOT.visuals, ids=lambda v: v.link)
def test_each_visual_lies_inside_its_collision(visual):
    points, _ = surface_points(visual.shape, visual.size, SPACING_M)
    in_link = to_base(origin_matrix(visual.origin), points)  # "base" = the link frame here
    covered = np.zeros(len(points), dtype=bool)
    for collision in collisions_of(visual.link):
        local = to_frame(origin_matrix(collision.origin), in_link)
        covered |= inside(collision.shape, collision.size, local, INSIDE_TOLERANCE_M)
    assert covered.all(), f"{(~covered).sum()} of {len(points)} surface points stick out"


@pytest.mark.parametrize("collision", ROBOT.collisions, ids=lambda c: c.link)
def test_no_collision_is_more_than_a_few_mm_larger_than_its_visual(collision):
    points, _ = surface_points(collision.shape, collision.size, SPACING_M)
    in_link = to_base(origin_matrix(collision.origin), points)
    nearest = np.full(len(points), np.inf)
    for visual in (v for v in ROBOT.visuals if v.link == collision.link):
        local = to_frame(origin_matrix(visual.origin), in_link)
        nearest = np.minimum(nearest, distance_to(visual.shape, visual.size, local))
    assert nearest.max() <= MAX_MARGIN_M + 1e-9
