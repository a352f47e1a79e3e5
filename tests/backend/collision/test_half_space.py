"""A plane obstacle is the half-space below it, however small its drawn extent: the
distance is the lowest point's height above it, negative below."""

import numpy as np
import pytest

from backend.collision import CollisionModel
from emulator.world.config import SceneConfig
from emulator.world.geometry import seabed_part
from protocol.site import pose_matrix

from .conftest import Thing, random_postures
from .oracle import BruteForce

COAL_EPS_M = 1e-6


def lowest(shape, size, pose, normal):
    """The smallest n . p over a box or cylinder at `pose` (exact, from its axes)."""
    height = normal @ pose[:3, 3]
    if shape == "box":
        return height - sum(abs(normal @ pose[:3, k]) * size[k] / 2 for k in range(3))
    along = normal @ pose[:3, 2]
    return height - abs(along) * size[1] / 2 - size[0] * np.sqrt(max(0.0, 1 - along * along))


@pytest.mark.parametrize(
    "plane",
    [
        seabed_part(SceneConfig()),
        Thing("slope", "plane", (0.1, 0.1), pose_matrix([1.2, 0.0, -1.1], [15.0, -10.0, 0.0])),
    ],
    ids=["seabed", "small tilted plane"],
)
def test_the_distance_is_the_height_of_the_lowest_point(plane, robot, kin):
    model = CollisionModel([plane], robot=robot, kinematics=kin)
    poses_of = BruteForce(robot, []).poses
    normal = plane.pose[:3, 2]
    offset = normal @ plane.pose[:3, 3]
    shapes = {c.link: (c.shape, c.size) for c in robot.collisions}
    rng = np.random.default_rng(8)
    below = 0
    for q in random_postures(kin, rng, 200):
        poses = poses_of(q, 0.03)
        heights = [
            lowest(*shapes[name], pose, normal) - offset
            for name, pose in poses.items()
            if name != "base_link"
        ]
        to_plane = [p for p in model.pairs_within(q, 0.03, np.inf) if p.other == plane.name]
        nearest = min(p.distance_m for p in to_plane)
        assert nearest == pytest.approx(min(heights), abs=COAL_EPS_M)
        below += nearest < 0.0
    assert below >= 5  # postures reaching under it are part of the comparison
