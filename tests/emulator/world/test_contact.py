"""Contact detection (`emulator/world/contact.py`): its verdicts against an oracle that
shares nothing with coal (the drawn primitives' surfaces sampled, `surfaces.py`), its
shortcuts against querying every pair every step, its bounds, and which touching is
intended."""

from __future__ import annotations

import math

import coal
import numpy as np
import pytest

from backend.ik import WdlsSolver
from backend.kinematics import ArmKinematics
from emulator.gripper import Actuator
from emulator.world import geometry as geo
from emulator.world import tasks
from emulator.world.clearance import DISTANCE_ERROR_M
from emulator.world.contact import CONTACT_TOLERANCE_M, ContactMonitor, Grips, _Poses
from emulator.world.meshes import scene_primitives
from emulator.world.solids import ArmChain, shape_of
from emulator.world.world import World
from protocol.messages import ValveCommand
from rig.scenario.model import OperatorPostures

from .conftest import (
    INTERNAL_PERIOD_S,
    JAW_MAX_M,
    JAW_SPEED_M_S,
    TOOL_STROKE_S,
    WORLD_PERIOD_S,
)
from .surfaces import Sampled, judge

OPEN, CLOSE, STOP = ValveCommand.OPEN, ValveCommand.CLOSE, ValveCommand.STOP

SPACING_M = 0.004  # surface samples at most this far apart
POSTURES = 100
TRAJECTORY_STEPS = 1500
STEP_RAD = 0.006  # a joint's travel per 10 ms world step at most, about its top speed
LENIENT_FRACTION = 0.1  # at most this share of the near pairs may be too close to call
TOL = CONTACT_TOLERANCE_M
RESTING_TOUCHES = {("tool_finger_a", "bucket_floor"), ("tool_finger_b", "bucket_floor")}


@pytest.fixture(scope="module")
def monitor(scene, robot) -> ContactMonitor:
    return ContactMonitor(scene, robot)


def joint_box(robot) -> tuple[np.ndarray, np.ndarray]:
    lower = np.array([max(j.lower, -math.pi) for j in robot.arm_joints])
    upper = np.array([min(j.upper, math.pi) for j in robot.arm_joints])
    return lower, upper


def drawn_names(scene, robot) -> dict[str, str]:
    """The monitor's solid names -> the names the world draws them under (meshes.py)."""
    names = {f"rov_{box.name}": box.name for box in scene.rov}
    for k, visual in enumerate(robot.visuals):
        names[visual.link] = f"arm_{visual.link}_{k}"
    return names


class Posture:
    """A random state of the world: joint angles, finger travel, tool opening, the tool
    held at the TCP (as seized at the grasp pose) or resting in its bucket."""

    def __init__(self, scene, robot, rng: np.random.Generator, held: bool) -> None:
        lower, upper = joint_box(robot)
        self.q = rng.uniform(lower, upper)
        self.jaw_m = float(rng.uniform(0.0, 0.05))
        self.opening = float(rng.uniform(0.0, 1.0))
        frames = geo.arm_link_frames(robot, self.q, self.jaw_m)
        self.tool_in_tcp = tasks.canonical_tool_in_tcp(scene) if held else None
        self.tool_pose = frames["tcp"] @ self.tool_in_tcp if held else geo.initial_tool_pose(scene)
        self.frames = frames

    def touching(self, monitor: ContactMonitor) -> frozenset[tuple[str, str]]:
        """What the monitor measures touching here, every pair measured (the grasp rules
        spare some pairs the measuring; here the geometry is on trial, not the rules)."""
        monitor.forget()
        inputs = [*self.q.tolist(), self.jaw_m, self.opening]
        monitor.update(
            inputs[:6], self.jaw_m, self.tool_pose, self.tool_in_tcp, self.opening, Grips()
        )
        monitor._query(np.arange(len(monitor.pairs)), _Poses(monitor, inputs, self.tool_pose))
        names = monitor.pair_names
        return frozenset(names[p] for p in np.flatnonzero(monitor._touching).tolist())


def test_verdicts_agree_with_the_sampled_surfaces(scene, robot, monitor):
    """Over random postures, every pair the monitor checks is touching exactly when the
    drawn solids' sampled surfaces say so (where they can tell, i.e. all but a thin band
    round the tolerance); the postures include enough touching and near pairs to mean it."""
    rng = np.random.default_rng(11)
    names = drawn_names(scene, robot)
    scene_solids = {s.name for s in monitor.solids if s.carrier == "scene"}
    static: dict[str, Sampled] = {}
    counts = {True: 0, False: 0, None: 0}
    near = 0
    for k in range(POSTURES):
        posture = Posture(scene, robot, rng, held=k % 2 == 0)
        touching = posture.touching(monitor)
        drawn = {
            p.name: p
            for p in scene_primitives(
                scene, robot, posture.frames, posture.tool_pose, posture.opening
            )
        }
        moving: dict[str, Sampled] = {}

        def sampled(name: str, cache: dict, drawn=drawn) -> Sampled | geo.Primitive:
            primitive = drawn[names.get(name, name)]
            if primitive.shape == "plane":
                return primitive
            if name not in cache:
                cache[name] = Sampled.of(primitive, SPACING_M)
            return cache[name]

        for a, b in monitor.pair_names:  # the first is the arm's or the tool's
            cache_b = static if b in scene_solids else moving
            verdict = judge(sampled(a, moving), sampled(b, cache_b), CONTACT_TOLERANCE_M)
            counts[verdict.touching] += 1
            near += verdict.distance_m < 0.05
            if verdict.touching is not None:
                assert ((a, b) in touching) is verdict.touching, (k, a, b, verdict)
    assert counts[True] >= 50, counts
    assert counts[None] <= LENIENT_FRACTION * near, (counts, near)


def _trajectory(scene, robot, rng, steps: int, touches):
    """A walk in world steps from random posture to random posture, every other one where
    something touches (``touches(q)``), the fingers and the tool's jaws moving too, the
    tool held for the second half: (q, jaw_m, opening, held) per step."""
    lower, upper = joint_box(robot)
    q = rng.uniform(lower, upper)
    target, into = q, False
    jaw_m, opening = 0.02, 0.5
    for k in range(steps):
        if np.max(np.abs(target - q)) < STEP_RAD:
            into = not into
            target = rng.uniform(lower, upper)
            while into and not touches(target):
                target = rng.uniform(lower, upper)
        q = q + np.clip(target - q, -STEP_RAD, STEP_RAD)
        jaw_m = float(np.clip(jaw_m + rng.normal(0.0, 5e-4), 0.0, 0.05))
        opening = float(np.clip(opening + rng.normal(0.0, 5e-3), 0.0, 1.0))
        yield q.copy(), jaw_m, opening, k >= steps // 2


class EveryPair:
    """The touching pairs by querying coal for every pair the monitor checks, on the
    drawn primitives (`meshes.scene_primitives`, link poses from `protocol.urdf`): none
    of the monitor's shortcuts, its link chain or its tool bookkeeping."""

    def __init__(self, scene, robot, monitor: ContactMonitor) -> None:
        self.scene, self.robot, self.pairs = scene, robot, monitor.pair_names
        self.names = drawn_names(scene, robot)
        self.request, self.result = coal.DistanceRequest(), coal.DistanceResult()

    def distances(self, q, jaw_m, tool_pose, opening) -> np.ndarray:
        """Every checked pair's signed distance, in the monitor's pair order, m."""
        frames = geo.arm_link_frames(self.robot, q, jaw_m)
        drawn = {
            p.name: p for p in scene_primitives(self.scene, self.robot, frames, tool_pose, opening)
        }
        solids = {}
        for name in {n for pair in self.pairs for n in pair}:
            p = drawn[self.names.get(name, name)]
            pose = coal.Transform3s(np.ascontiguousarray(p.pose[:3, :3]), p.pose[:3, 3].copy())
            solids[name] = (shape_of(p), pose)
        distances = []
        for a, b in self.pairs:
            self.result.clear()
            distances.append(coal.distance(*solids[a], *solids[b], self.request, self.result))
        return np.array(distances)

    def touching(self, q, jaw_m, tool_pose, opening) -> frozenset[tuple[str, str]]:
        distances = self.distances(q, jaw_m, tool_pose, opening)
        return frozenset(p for p, d in zip(self.pairs, distances, strict=True) if d <= TOL)


def test_skipping_far_pairs_misses_nothing(scene, robot):
    """Stepped along a trajectory, the monitor (querying a pair only when its bound says
    it may have come near) finds exactly what querying every pair every step finds."""
    rng = np.random.default_rng(5)
    stepped = ContactMonitor(scene, robot)
    reference = EveryPair(scene, robot, stepped)
    canonical = tasks.canonical_tool_in_tcp(scene)
    tcp = geo.LinkPose(robot, "tcp")
    resting = geo.initial_tool_pose(scene)

    def touches(q: np.ndarray) -> bool:
        return bool(reference.touching(q, 0.02, resting, 0.5) - RESTING_TOUCHES)

    seen, changes, before = set(), 0, frozenset()
    for q, jaw_m, opening, held in _trajectory(scene, robot, rng, TRAJECTORY_STEPS, touches):
        tool_in_tcp = canonical if held else None
        tool_pose = tcp(q, jaw_m) @ canonical if held else resting
        stepped.update(q.tolist(), jaw_m, tool_pose, tool_in_tcp, opening, Grips(held))
        judged = reference.touching(q, jaw_m, tool_pose, opening) - stepped.excused_now
        assert stepped.touching == judged
        seen |= stepped.touching
        changes += stepped.touching != before
        before = stepped.touching
    assert len(seen) >= 5 and changes >= 20, (seen, changes)  # it did run into things


def test_no_point_of_a_solid_moves_farther_than_its_sweep_bound(scene, robot, monitor):
    """ArmChain's bound: a solid's farthest point from its link's origin, moved by random
    joint and finger changes, travels no more than sum |change| x sweep radius."""
    rng = np.random.default_rng(2)
    chain = ArmChain(robot)
    lower, upper = joint_box(robot)
    arm = [s for s in monitor.solids if s.carrier == "arm"]
    for scale in (1e-3, 0.05, 1.0):
        for _ in range(100):
            before = rng.uniform(lower, upper)
            after = before + rng.normal(0.0, scale, 6)
            jaw0, jaw1 = rng.uniform(0.0, 0.05, 2)
            f0, f1 = chain.frames(before, jaw0), chain.frames(after, jaw1)
            change = np.abs(np.append(after - before, jaw1 - jaw0))
            for solid in arm:
                corners = geo.Primitive("box", (1.0, 1.0, 1.0), np.eye(4), (0, 0, 0), "").corners()
                local = corners / np.linalg.norm(corners, axis=1)[:, None] * solid.reach_m
                p0 = geo.transform_points(f0[solid.link], local)
                p1 = geo.transform_points(f1[solid.link], local)
                bound = chain.sweep_radii(solid.link, solid.reach_m) @ change
                assert np.linalg.norm(p1 - p0, axis=1).max() <= bound + 1e-12, solid.name


def test_no_pair_comes_nearer_than_its_sweep_bound_allows(scene, robot):
    """The bound the monitor skips queries by, per pair: its distance changes by no more
    than sum |change| x the pair's radius, a joint that moves both counting for neither;
    the tool held (riding the TCP) and resting, the fingers and the tool's jaws moving."""
    rng = np.random.default_rng(8)
    lower, upper = joint_box(robot)
    canonical = tasks.canonical_tool_in_tcp(scene)
    tcp = geo.LinkPose(robot, "tcp")
    for held in (False, True):
        monitor = ContactMonitor(scene, robot)
        reference = EveryPair(scene, robot, monitor)
        radii = None
        for scale in (1e-3, 0.03):
            for _ in range(10):
                q0 = rng.uniform(lower, upper)
                q1 = q0 + rng.normal(0.0, scale, 6)
                (j0, j1), (o0, o1) = rng.uniform(0.0, 0.05, 2), rng.uniform(0.0, 1.0, 2)
                poses = [
                    tcp(q, j) @ canonical if held else geo.initial_tool_pose(scene)
                    for q, j in ((q0, j0), (q1, j1))
                ]
                if radii is None:
                    monitor.update(
                        q0.tolist(), j0, poses[0], canonical if held else None, o0, Grips(held)
                    )
                    radii = monitor._clear._radii
                d0 = reference.distances(q0, j0, poses[0], o0)
                d1 = reference.distances(q1, j1, poses[1], o1)
                change = np.abs(np.concatenate([q1 - q0, [j1 - j0, o1 - o0]]))
                assert np.all(np.abs(d1 - d0) <= radii @ change + DISTANCE_ERROR_M), held


def test_the_chain_places_every_link_as_the_urdf_does(robot):
    rng = np.random.default_rng(4)
    chain = ArmChain(robot)
    lower, upper = joint_box(robot)
    for _ in range(50):
        q, jaw = rng.uniform(lower, upper), float(rng.uniform(0.0, 0.05))
        expected = geo.arm_link_frames(robot, q, jaw)
        for link, pose in chain.frames(q, jaw).items():
            np.testing.assert_allclose(pose, expected[link], atol=1e-12)


def test_neighbouring_links_and_fixed_solids_are_never_checked(monitor):
    pairs = set(monitor.pair_names)
    for a, b in [
        ("upper_arm_link", "forearm_link"),  # parent and child
        ("base_link", "upper_arm_link"),  # two apart: they overlap across the shoulder
        ("forearm_link", "wrist_yaw_link"),
        ("jaw_left_finger", "jaw_right_finger"),  # on the same parent
        ("wrist_roll_link", "jaw_left_finger"),
        ("base_link", "rov_frame"),  # the base is mounted on the ROV
        ("rov_frame", "seabed"),  # neither moves
        ("tool_body", "tool_handle"),  # one solid, in parts
    ]:
        assert (a, b) not in pairs and (b, a) not in pairs
    for pair in [
        ("base_link", "forearm_link"),
        ("upper_arm_link", "wrist_yaw_link"),
        ("wrist_pitch_link", "jaw_left_finger"),
        ("jaw_left_finger", "tool_handle"),
        ("tool_finger_a", "bucket_floor"),
        ("tool_body", "base_link"),
        ("forearm_link", "seabed"),
    ]:
        assert pair in pairs or pair[::-1] in pairs, pair


# -- what is intended --------------------------------------------------------------------------
Q_SEED = np.radians([0.0, 20.0, -60.0, 40.0, 0.0, 0.0])


def test_the_resting_tool_on_its_bucket_floor_is_no_contact(scene, robot):
    """It stands on its fingertips (touching, EveryPair finds), excused: nothing moves it."""
    m = ContactMonitor(scene, robot)
    resting = geo.initial_tool_pose(scene)
    began, _ = m.update(Q_SEED.tolist(), 0.0, resting, None, 1.0, Grips())
    assert EveryPair(scene, robot, m).touching(Q_SEED, 0.0, resting, 1.0) >= RESTING_TOUCHES
    assert m.excused_now >= RESTING_TOUCHES
    assert began == [] and m.contacts == []


def _at_handle(scene, robot, jaw_m: float):
    """The monitor's inputs with the TCP at the handle's grasp pose (by IK)."""
    result = WdlsSolver(ArmKinematics.from_urdf()).solve(tasks.handle_grasp_pose(scene), Q_SEED)
    assert result.success, result.reason
    return np.asarray(result.q), jaw_m


def test_fingers_on_the_handle_are_a_contact_unless_closing_on_it_or_holding_it(scene, robot):
    """A closed jaw pushed onto the handle touches the tool's handle and body: a contact
    that stops the arm; the same fingers closing round it (the handle between them) or
    holding it are what they are for."""
    q, jaw_m = _at_handle(scene, robot, 0.015)  # closed on the 30 mm bar
    resting = geo.initial_tool_pose(scene)
    m = ContactMonitor(scene, robot)
    began, _ = m.update(q, jaw_m, resting, None, 1.0, Grips())
    bodies = {c.bodies for c in began}
    assert ("jaw_left_finger", "tool_body") in bodies and m.stops() != m_free(m)
    assert any(c.blocks for c in began)
    _, ended = m.update(q, jaw_m, resting, None, 1.0, Grips(jaw_on_tool=True))
    assert {c.bodies for c in ended} == bodies and m.contacts == []
    assert m.stops() == m_free(m)
    m2 = ContactMonitor(scene, robot)
    tcp = geo.LinkPose(robot, "tcp")(q, jaw_m)
    held = np.linalg.inv(tcp) @ resting
    began, _ = m2.update(q, jaw_m, resting, held, 1.0, Grips(tool_held=True, jaw_on_tool=True))
    assert began == [] and bodies <= m2.excused_now


def m_free(m: ContactMonitor) -> tuple[list[float], list[float]]:
    n = len(m.stops()[0])
    return [-math.inf] * n, [math.inf] * n


def test_intended_touching_stays_intended_until_the_two_part(scene, robot):
    """Fingers opening off a released handle still touch the tool's body for a moment:
    not a contact; once apart, closing on the body again is one."""
    q, _ = _at_handle(scene, robot, 0.015)
    resting = geo.initial_tool_pose(scene)
    m = ContactMonitor(scene, robot)
    held = Grips(tool_held=True, jaw_on_tool=True)
    tcp = geo.LinkPose(robot, "tcp")(q, 0.015)
    tool_in_tcp = np.linalg.inv(tcp) @ resting
    m.update(q, 0.015, resting, tool_in_tcp, 1.0, held)
    assert ("jaw_left_finger", "tool_body") in m.excused_now  # not even measured
    began, _ = m.update(q, 0.016, resting, None, 1.0, Grips())  # released, opening
    assert began == [] and ("jaw_left_finger", "tool_body") in m.touching
    for jaw_m in np.linspace(0.016, 0.04, 10):
        began, _ = m.update(q, float(jaw_m), resting, None, 1.0, Grips())
        assert began == []
    # Once apart, the fingers closing on the resting tool again without the handle
    # between them is a contact.
    began, _ = m.update(q, 0.015, resting, None, 1.0, Grips())
    assert began


# -- the task, by joint angles ------------------------------------------------------------------
STAND_OFF_M = 0.15
# The tool stands on the bucket's floor, 0.22 m below the rim, but the shoulder reaches its
# limit after about 0.22 m of drawing it out along its axis: the rest of the way out, the
# tool brushes the bucket, as it does on any way out (the bucket is excused until left).
LIFT_M = 0.2
WAYPOINT_M = 0.005


def _backed_off(pose: np.ndarray, distance_m: float) -> np.ndarray:
    out = pose.copy()
    out[:3, 3] -= distance_m * pose[:3, 0]
    return out


class _ArmDriver:
    """Steps a World by joint angles as the node does: the jaw and the tool at 1 kHz,
    the world at 100 Hz; the arm follows straight TCP lines (IK every 5 mm)."""

    def __init__(self, world) -> None:
        self.world, self.q, self.time_s = world, Q_SEED.copy(), 0.0
        self.solver = WdlsSolver(ArmKinematics.from_urdf())
        self.jaw = Actuator(0.0, JAW_MAX_M, JAW_SPEED_M_S)
        self.tool = Actuator(1.0, 1.0, 1.0 / TOOL_STROKE_S)

    def step(self, jaw: ValveCommand = STOP, tool: ValveCommand = STOP) -> None:
        world = self.world
        self.jaw.command, self.tool.command = jaw, tool
        self.jaw.block_at, self.tool.block_at = world.jaw_block_at(), world.tool_block_at()
        for _ in range(round(WORLD_PERIOD_S / INTERNAL_PERIOD_S)):
            self.jaw.step(INTERNAL_PERIOD_S)
            self.tool.step(INTERNAL_PERIOD_S)
        self.time_s = round(self.time_s + WORLD_PERIOD_S, 9)
        openings = (self.jaw.opening, self.tool.opening)
        q = self.q.tolist()
        world.step_arm(self.time_s, q, openings[0], jaw == CLOSE, openings[1], tool == CLOSE)

    def hold(self, seconds: float, **valves) -> None:
        for _ in range(round(seconds / WORLD_PERIOD_S)):
            self.step(**valves)

    def line_to(self, goal: np.ndarray) -> None:
        start = self.world.tcp_frame(self.q, self.jaw.opening / 2)
        n = max(1, math.ceil(np.linalg.norm(goal[:3, 3] - start[:3, 3]) / WAYPOINT_M))
        for k in range(1, n + 1):
            pose = goal.copy()
            pose[:3, 3] = start[:3, 3] + (goal[:3, 3] - start[:3, 3]) * k / n
            result = self.solver.solve(pose if k < n else goal, self.q)
            assert result.success, result.reason
            self.q = np.asarray(result.q)
            self.step()

    def joints_to(self, q: np.ndarray, seconds: float) -> None:
        start = self.q.copy()
        steps = round(seconds / WORLD_PERIOD_S)
        for k in range(1, steps + 1):
            self.q = start + (q - start) * k / steps
            self.step()


def test_the_task_done_by_joint_angles_touches_nothing_it_should_not(scene, robot):
    """Approach the handle along the approach, seize it, draw the tool out along its own
    axis, carry it over to the cable, come down onto it and close the tool: the grasps
    succeed, touching what they mean to (the fingers on the handle, the tool's fingers on
    the cable and the seabed beside it), and not one contact is counted."""
    postures = OperatorPostures()  # the scripted operator's, from the shipped rig.toml
    world = World(scene, robot)
    arm = _ArmDriver(world)
    reference = EveryPair(scene, robot, world._contact)

    def touching_kinds() -> set[tuple[str, str]]:
        """What touches now, by EveryPair, as (solid, what the other belongs to)."""
        now = reference.touching(arm.q, arm.jaw.opening / 2, world.tool_pose, arm.tool.opening)
        return {(a, b.split("_")[0]) for a, b in now}

    assert ("tool_finger_a", "bucket") in touching_kinds()  # standing on the floor
    grasp = tasks.handle_grasp_pose(scene)
    arm.joints_to(np.radians(postures.ready_posture_deg), 4.0)
    arm.hold(2.0, jaw=OPEN)
    arm.line_to(_backed_off(grasp, STAND_OFF_M))
    arm.line_to(grasp)
    arm.hold(1.5, jaw=CLOSE)
    assert world.seized
    assert ("jaw_left_finger", "tool") in touching_kinds()  # the jaw on the handle's end
    arm.line_to(_backed_off(grasp, LIFT_M))
    arm.joints_to(np.radians(postures.carry_posture_deg), 4.0)
    cable = tasks.cable_grip_tcp_pose(scene, 2, tool_in_tcp=world.tool_in_tcp)
    arm.line_to(_backed_off(cable, STAND_OFF_M))
    arm.line_to(cable)
    arm.hold(2.5, tool=CLOSE)
    assert world.cable_gripped
    assert ("tool_finger_a", "cable") in touching_kinds()
    truth = world.truth()
    assert truth["contacts_begun"] == 0, [e for e in truth["events"] if "contact" in e["kind"]]
