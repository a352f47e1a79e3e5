"""Which pairs the model measures, and the sampling that decided the two left out."""

import coal
import numpy as np

from backend.collision import EXCLUDED_BY_DESIGN, CollisionModel, solids

from .conftest import Q_BOOT, default_scene, random_postures
from .oracle import BruteForce

# The URDF's chain, link by link (the jaw's two fingers both hang on the roll link).
JOINED = [
    ("base_link", "shoulder_link"),
    ("shoulder_link", "upper_arm_link"),
    ("upper_arm_link", "forearm_link"),
    ("forearm_link", "wrist_pitch_link"),
    ("wrist_pitch_link", "wrist_yaw_link"),
    ("wrist_yaw_link", "wrist_roll_link"),
    ("wrist_roll_link", "jaw_left_finger"),
    ("wrist_roll_link", "jaw_right_finger"),
]
SAMPLES = 400
MIN_EXCLUDED_CONTACT_SHARE = 0.2  # a left-out pair is in contact this often (or more) ...
MAX_COUNTED_CONTACT_SHARE = 0.02  # ... a measured one this rarely (or less)
BOOT_SELF_CLEARANCE_M = 0.03


def test_every_moving_solid_meets_every_obstacle_and_the_base_none(model):
    bodies, obstacles = set(model.bodies), set(model.obstacles)
    with_obstacles = {p for p in model.pairs if p[1] in obstacles}
    assert with_obstacles == {(b, o) for b in bodies - {"base_link"} for o in obstacles}


def test_arm_pairs_are_all_but_the_joined_and_the_excluded(model):
    bodies = set(model.bodies)
    measured = {frozenset(p) for p in model.pairs if p[1] in bodies}
    every = {frozenset((a, b)) for a in bodies for b in bodies if a != b}
    assert measured == every - {frozenset(p) for p in JOINED} - set(EXCLUDED_BY_DESIGN)
    assert len(measured) == len([p for p in model.pairs if p[1] in bodies])  # no repeats


def test_the_left_out_pairs_touch_by_construction_and_the_measured_ones_rarely(robot, kin):
    """Over random postures (coal, at poses from the URDF reader's own kinematics): the
    excluded pairs are in contact often, the fingers always when closed; every measured
    pair of arm solids only now and then."""
    oracle = BruteForce(robot, [])
    geometry = {c.link: solids.geometry(c.shape, c.size) for c in robot.collisions}
    measured = [p for p in CollisionModel([], robot=robot, kinematics=kin).pairs]
    request, result = coal.DistanceRequest(), coal.DistanceResult()

    def distance(poses, a, b):
        result.clear()
        placed = [solids.transform(poses[a]), solids.transform(poses[b])]
        return coal.distance(geometry[a], placed[0], geometry[b], placed[1], request, result)

    rng = np.random.default_rng(3)
    contacts = {p: 0 for p in [*measured, *(tuple(sorted(p)) for p in EXCLUDED_BY_DESIGN)]}
    closed_apart = 0
    for q, jaw in zip(
        random_postures(kin, rng, SAMPLES), rng.uniform(0, 0.05, SAMPLES), strict=True
    ):
        poses = oracle.poses(q, jaw)
        for a, b in contacts:
            contacts[a, b] += distance(poses, a, b) <= 0.0
        closed = oracle.poses(q, 0.0)
        closed_apart += distance(closed, "jaw_left_finger", "jaw_right_finger") > 0.0
    assert closed_apart == 0
    for pair in EXCLUDED_BY_DESIGN:
        if "base_link" in pair:
            assert contacts[tuple(sorted(pair))] >= MIN_EXCLUDED_CONTACT_SHARE * SAMPLES
    for pair in measured:
        assert contacts[pair] <= MAX_COUNTED_CONTACT_SHARE * SAMPLES, pair


def test_the_boot_posture_is_clear_of_itself_and_the_default_scene(robot, kin):
    model = CollisionModel(default_scene(), robot=robot, kinematics=kin)
    bodies = set(model.bodies)
    for jaw in (0.0, 0.05):
        near = model.pairs_within(Q_BOOT, jaw, 1.0)
        own = [p for p in near if p.other in bodies]
        assert min(p.distance_m for p in own) >= BOOT_SELF_CLEARANCE_M
        assert model.clearance(Q_BOOT, jaw).distance_m > 0.0
