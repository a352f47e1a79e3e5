"""The world's grasp physics, driven like the emulator node drives it: the real jaw and tool
actuators closing at their rates, stopped where the world says something blocks them."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.world import geometry as geo
from emulator.world import tasks
from emulator.world.config import SceneConfig
from emulator.world.grasp import RELEASE_MARGIN_M, finger_faces, handle_fit
from emulator.world.world import World
from protocol.messages import ActuatorState, ValveCommand

from .conftest import JAW_SPEED_M_S, TOOL_STROKE_S, WORLD_PERIOD_S, Driver, moved

OPEN, CLOSE = ValveCommand.OPEN, ValveCommand.CLOSE
JUST_MM = 1.0  # "just inside / just outside" a tolerance, mm
JUST_DEG = 1.0
POSE_TOL = 1e-9
TIMING_TOL_S = 2 * WORLD_PERIOD_S  # events are seen at the world's step
HANDLE_D_M = 0.03  # default handle diameter
CABLE_GRIP_POINT = 2


def kinds(world) -> list[str]:
    return [e.kind for e in world.events]


# -- seizing the handle -----------------------------------------------------------------------
def test_jaw_closing_on_the_handle_at_the_grasp_pose_seizes_it(world, driver, scene):
    grasp = tasks.handle_grasp_pose(scene)
    assert world.jaw_block_at() is None
    driver.seize(grasp)
    assert world.seized
    assert driver.jaw.opening == pytest.approx(HANDLE_D_M, abs=POSE_TOL)
    assert driver.jaw.state == ActuatorState.BLOCKED
    assert world.jaw_block_at() == pytest.approx(HANDLE_D_M)
    np.testing.assert_allclose(world.tool_in_tcp, tasks.canonical_tool_in_tcp(scene), atol=1e-9)
    assert kinds(world).count("tool_seized") == 1


def _fingertip_beyond_tcp_mm(robot) -> float:
    """From the URDF by hand: finger boxes reach origin x + half their length beyond the
    roll flange; the TCP sits tcp_fixed's x beyond it."""
    reach = max(v.origin.xyz[0] + v.size[0] / 2 for v in robot.visuals if "finger" in v.link)
    return 1000 * (reach - robot.joint("tcp_fixed").origin.xyz[0])


def _offset_cases(scene, robot):
    tol = scene.grasp.handle_position_tolerance_mm
    tip = _fingertip_beyond_tcp_mm(robot)
    bar_end = 500 * scene.tool.handle.length_m
    # (TCP offset in its own axes mm, rule that fails just outside)
    return [
        ((0.0, 1.0, 0.0), tol, "from the grip centre"),  # along the finger travel
        ((1.0, 0.0, 0.0), tol, "from the grip centre"),  # handle deeper between the fingers
        ((-1.0, 0.0, 0.0), tip, "fingers' faces"),  # handle beyond the fingertips
        ((0.0, 0.0, 1.0), bar_end + tol, "from the grip centre"),  # off the bar's end
    ]


@pytest.mark.parametrize("case", range(4))
@pytest.mark.parametrize("inside", [True, False])
def test_position_tolerance_just_inside_and_just_outside(world, scene, robot, case, inside):
    direction, limit_mm, rule = _offset_cases(scene, robot)[case]
    distance_m = (limit_mm + (-JUST_MM if inside else JUST_MM)) / 1000
    tcp = moved(tasks.handle_grasp_pose(scene), np.multiply(direction, distance_m))
    driver = Driver(world)
    driver.seize(tcp, open_to_m=0.1)  # wide open: the fit is never the binding rule here
    assert world.seized is inside
    fit = handle_fit(scene, finger_faces(robot), world.tool_pose, tcp)
    if inside:
        assert driver.jaw.opening == pytest.approx(HANDLE_D_M, abs=POSE_TOL)
    else:
        assert rule in fit.reason
        assert driver.jaw.opening == 0.0 and world.jaw_block_at() is None
        np.testing.assert_array_equal(world.tool_pose, geo.initial_tool_pose(scene))


@pytest.mark.parametrize("axis", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)])
@pytest.mark.parametrize("inside", [True, False])
def test_angle_tolerance_just_inside_and_just_outside(world, driver, scene, axis, inside):
    angle = scene.grasp.handle_angle_tolerance_deg + (-JUST_DEG if inside else JUST_DEG)
    tcp = moved(tasks.handle_grasp_pose(scene), rotvec_deg=np.multiply(axis, angle))
    driver.seize(tcp)
    assert world.seized is inside


def test_a_jaw_not_open_wide_enough_to_pass_the_bar_does_not_seize(world, driver, scene):
    """Handle 20 mm off-centre, inside the tolerance, but the jaw opens to 60 mm only: a
    finger lands on the bar (20 + 15 > 30 mm)."""
    tcp = moved(tasks.handle_grasp_pose(scene), (0.0, 0.02, 0.0))
    driver.seize(tcp, open_to_m=0.06)
    assert not world.seized and driver.jaw.opening == 0.0


def test_a_closed_jaw_brought_onto_the_handle_cannot_seize_it(world, driver, scene):
    driver.run(0.5, tasks.handle_grasp_pose(scene), jaw=CLOSE)
    assert not world.seized and world.jaw_block_at() is None


@pytest.mark.parametrize(
    ("offset_m", "turn_deg"),
    [((0.0, 0.015, 0.02), (0.0, 0.0, 0.0)), ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0))],
)
def test_seizing_centres_the_bar_between_the_fingers(world, driver, scene, offset_m, turn_deg):
    """Off 15 mm along the fingers (and 20 mm along the bar), or turned 10 deg about the
    approach: the fingers push the bar onto their mid-plane and square it to their faces;
    the offset along the bar stays."""
    tcp = moved(tasks.handle_grasp_pose(scene), offset_m, rotvec_deg=turn_deg)
    driver.seize(tcp)
    assert world.seized
    handle = np.linalg.inv(tcp) @ tasks.handle_pose(scene, world.tool_pose)
    np.testing.assert_allclose(handle[:3, 3], [0.0, 0.0, -offset_m[2]], atol=1e-9)
    np.testing.assert_allclose(abs(handle[2, 0]), 1.0, atol=1e-9)  # bar along TCP z


def test_the_seized_tool_moves_rigidly_with_the_tcp(world, driver, scene):
    driver.seize(tasks.handle_grasp_pose(scene))
    offset = world.tool_in_tcp.copy()
    rng = np.random.default_rng(7)
    for _ in range(5):
        tcp = np.eye(4)
        tcp[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        tcp[:3, 3] = rng.uniform(-1.5, 1.5, 3)
        driver.run(WORLD_PERIOD_S, tcp)
        np.testing.assert_allclose(world.tool_pose, tcp @ offset, atol=POSE_TOL)
        # independently: the tool's jaws stay T_tool beyond the TCP along its approach
        centre, _ = geo.tool_grip(scene.tool, world.tool_pose)
        np.testing.assert_allclose(centre, tcp[:3, 3] + 0.3 * tcp[:3, 0], atol=1e-9)
    assert world.seized and np.array_equal(world.tool_in_tcp, offset)


def test_opening_the_jaw_releases_the_tool_where_it_is(world, driver, scene):
    driver.seize(tasks.handle_grasp_pose(scene))
    carried = moved(tasks.handle_grasp_pose(scene), (-0.2, 0.1, 0.05), rotvec_deg=(0, 0, 20))
    driver.run(0.1, carried)
    there = world.tool_pose.copy()
    driver.run(0.2, carried, jaw=OPEN)
    assert not world.seized and world.tool_in_tcp is None
    released = [e for e in world.events if e.kind == "tool_released"]
    assert len(released) == 1
    step_m = JAW_SPEED_M_S * WORLD_PERIOD_S
    assert 0 < released[0].detail["opening_m"] - HANDLE_D_M - RELEASE_MARGIN_M <= step_m + 1e-12
    driver.run(0.1, np.eye(4))  # the arm goes away: the tool stays (no gravity)
    np.testing.assert_allclose(world.tool_pose, there, atol=POSE_TOL)


# -- gripping the cable -----------------------------------------------------------------------
def _cable_frame(scene):
    """The tool at the cable, and in its fingers' plane the unit normal ``n`` to the cable
    pointing toward the fingertips, with the fingers' travel axis and the cable tangent."""
    tool = tasks.cable_grip_tool_pose(scene, CABLE_GRIP_POINT)
    centre, travel = geo.tool_grip(scene.tool, tool)
    _, tangent = tasks.cable_point(scene, CABLE_GRIP_POINT)
    n = geo.unit(np.cross(travel, tangent))
    n = n if np.dot(n, -tool[:3, 2]) > 0 else -n
    return tool, centre, travel, tangent, n


def _tool_at_cable(scene, toward_mm=0.0, travel_mm=0.0, turn_deg=0.0) -> np.ndarray:
    """The cable grip tool pose moved ``toward_mm`` along n (onto the cable), ``travel_mm``
    along the finger travel, and turned ``turn_deg`` to tilt the fingers' plane toward
    the cable's tangent, about the grip centre."""
    tool, centre, travel, _, n = _cable_frame(scene)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec(np.radians(turn_deg) * n).as_matrix()
    pivot = geo.translation(centre) @ turn @ geo.translation(-centre)
    shift = (toward_mm * n + travel_mm * travel) / 1000
    return geo.translation(shift) @ pivot @ tool


def _back_off_limit_mm(scene) -> float:
    """How far the tool can back off the cable before its axis leaves the finger faces:
    the faces' support along n (fingertips tip_beyond past the grip centre, half width
    either side), with n at the approach pitch to the tool's axis."""
    tool, _, _, _, n = _cable_frame(scene)
    along_tool = float(np.dot(n, -tool[:3, 2]))
    jaws = scene.tool.jaws
    return 1000 * (
        along_tool * jaws.tip_beyond_m + np.sqrt(1 - along_tool**2) * jaws.finger_width_m / 2
    )


@pytest.mark.parametrize(
    ("move", "gripped"),
    [
        ({}, True),
        ({"travel_mm": 30.0 - JUST_MM}, True),  # along the finger travel: the tolerance
        ({"travel_mm": 30.0 + JUST_MM}, False),
        ({"toward_mm": 30.0 - JUST_MM}, True),  # pushed down past it: the tolerance
        ({"toward_mm": 30.0 + JUST_MM}, False),
        ({"toward_mm": "-limit+"}, True),  # backed off: the fingertips still reach round it
        ({"toward_mm": "-limit-"}, False),
        ({"turn_deg": 30.0 - JUST_DEG}, True),  # the cable across the fingers' plane
        ({"turn_deg": 30.0 + JUST_DEG}, False),
    ],
)
def test_cable_grip_inside_and_outside_the_tolerances(world, scene, move, gripped):
    if isinstance(move.get("toward_mm"), str):
        inside = move["toward_mm"].endswith("+")
        move = {"toward_mm": -(_back_off_limit_mm(scene) + (-JUST_MM if inside else JUST_MM))}
    world.place("tool", _tool_at_cable(scene, **move))
    driver = Driver(world, tool_opening=1.0)
    driver.run(TOOL_STROKE_S + 0.1, np.eye(4), tool=CLOSE)
    assert world.cable_gripped is gripped
    fraction = (2000 * scene.cable.radius_m - 10.0) / (120.0 - 10.0)
    if gripped:
        assert driver.tool.opening == pytest.approx(fraction, abs=POSE_TOL)
        assert driver.tool.state == ActuatorState.BLOCKED
        assert world.tool_block_at() == pytest.approx(fraction)
    else:
        assert driver.tool.opening == 0.0 and "cable_gripped" not in kinds(world)


def test_tool_jaws_too_narrow_to_pass_the_cable_do_not_grip(world, scene):
    world.place("tool", _tool_at_cable(scene))
    driver = Driver(world, tool_opening=0.2)  # a 32 mm gap round a 40 mm cable
    driver.run(1.0, np.eye(4), tool=CLOSE)
    assert not world.cable_gripped and driver.tool.opening == 0.0


# -- the whole task and its events ------------------------------------------------------------
def test_the_task_gives_one_timestamped_event_per_change(world, driver, scene):
    wall_start = time.time()
    grasp = tasks.handle_grasp_pose(scene)
    driver.seize(grasp)
    driver.run(0.5, tasks.cable_grip_tcp_pose(scene, CABLE_GRIP_POINT), jaw=CLOSE)
    driver.run(TOOL_STROKE_S, tasks.cable_grip_tcp_pose(scene, CABLE_GRIP_POINT), tool=CLOSE)
    driver.run(1.0, tasks.cable_grip_tcp_pose(scene, CABLE_GRIP_POINT), CLOSE, CLOSE)  # holds
    expected = ["jaw_opened", "jaw_closed", "tool_seized", "tool_closed", "cable_gripped"]
    assert kinds(world) == expected
    at = {e.kind: e.time_s for e in world.events}
    assert at["jaw_opened"] == pytest.approx(2 * WORLD_PERIOD_S)  # seen on the 2nd step
    assert at["tool_seized"] - at["jaw_closed"] == pytest.approx(
        (0.08 - HANDLE_D_M) / JAW_SPEED_M_S, abs=TIMING_TOL_S
    )
    fraction = (2000 * scene.cable.radius_m - 10.0) / 110.0
    assert at["cable_gripped"] - at["tool_closed"] == pytest.approx(
        (1.0 - fraction) * TOOL_STROKE_S, abs=TIMING_TOL_S
    )
    times = [e.time_s for e in world.events]
    assert times == sorted(times)
    assert all(wall_start <= e.wall_time <= time.time() for e in world.events)
    gripped = world.events[-1].detail
    assert gripped["tool_seized"] and gripped["distance_mm"] < 1.0
    driver.run(0.2, np.eye(4), tool=OPEN)  # the arm stays put: the TCP is not read for this
    assert kinds(world)[-2:] == ["tool_opened", "cable_released"]


def test_a_tool_seized_off_centre_reaches_the_cable_by_its_actual_offset(world, driver, scene):
    driver.seize(moved(tasks.handle_grasp_pose(scene), (0.01, 0.0, 0.03), rotvec_deg=(0, 8, 0)))
    assert world.seized
    tcp = tasks.cable_grip_tcp_pose(scene, CABLE_GRIP_POINT, tool_in_tcp=world.tool_in_tcp)
    driver.run(TOOL_STROKE_S, tcp, jaw=CLOSE, tool=CLOSE)
    np.testing.assert_allclose(
        world.tool_pose, tasks.cable_grip_tool_pose(scene, CABLE_GRIP_POINT), atol=1e-9
    )
    assert world.cable_gripped and world.seized


# -- reset, place, truth ----------------------------------------------------------------------
def test_place_is_refused_while_seized_and_for_unknown_objects(world, driver, scene):
    with pytest.raises(ValueError, match="movable objects are 'tool' and 'board'"):
        world.place("bucket", np.eye(4))
    with pytest.raises(ValueError, match="orthonormal"):
        world.place("tool", np.diag([1.0, 2.0, 1.0, 1.0]))
    driver.seize(tasks.handle_grasp_pose(scene))
    with pytest.raises(ValueError, match="seized"):
        world.place("tool", np.eye(4))


def test_place_moves_the_tool_and_reset_restores_the_scene(world, driver, scene):
    pose = geo.translation([1.6, 0.0, -1.2])
    world.place("tool", pose)
    np.testing.assert_array_equal(world.tool_pose, pose)
    assert world.events[-1].kind == "object_placed"
    assert world.events[-1].detail["position_m"] == [1.6, 0.0, -1.2]
    world.reset()
    np.testing.assert_array_equal(world.tool_pose, geo.initial_tool_pose(scene))
    driver.seize(tasks.handle_grasp_pose(scene))
    world.reset()
    assert not world.seized and world.jaw_block_at() is None
    np.testing.assert_array_equal(world.tool_pose, geo.initial_tool_pose(scene))
    assert kinds(world).count("scene_reset") == 2 and world.events[-1].kind == "scene_reset"


def test_truth_is_json_ready_and_consistent(world, driver, scene):
    driver.seize(tasks.handle_grasp_pose(scene))
    truth = json.loads(json.dumps(world.truth()))
    pose = np.array(truth["tool"]["pose"])
    np.testing.assert_allclose(pose, world.tool_pose)
    np.testing.assert_allclose(truth["tool"]["position_m"], pose[:3, 3])
    R = Rotation.from_quat(truth["tool"]["quaternion_xyzw"]).as_matrix()
    np.testing.assert_allclose(R, pose[:3, :3], atol=1e-12)
    assert truth["seized"] and not truth["cable_gripped"]
    assert truth["time_s"] == pytest.approx(driver.time_s)
    assert [e["kind"] for e in truth["events"]] == kinds(world)
    assert truth["contacts_begun"] == 0 and truth["contacts"] == []  # judged by `step_arm`


def test_the_tcp_frame_is_the_link_frames_tcp():
    """The world's cheap TCP pose against every link's pose from the URDF walk."""
    world = World(SceneConfig())
    rng = np.random.default_rng(7)
    limits = np.array([(j.lower, j.upper) for j in world.robot.arm_joints])
    limits = np.where(np.isfinite(limits), limits, [-np.pi, np.pi])
    lower, upper = limits[:, 0], limits[:, 1]
    for _ in range(50):
        q = rng.uniform(lower, upper)
        jaw = float(rng.uniform(0.0, 0.05))
        expected = world.link_frames(q, jaw)["tcp"]
        assert np.allclose(world.tcp_frame(q, jaw), expected, atol=1e-12)
