"""The canonical poses of the task: their geometry, and that the arm reaches them (the
backend's WDLS IK solves them; an independent FK from protocol.urdf confirms)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.ik import WdlsSolver
from backend.kinematics import ArmKinematics
from emulator.config import EmulatorConfig
from emulator.world import geometry as geo
from emulator.world import tasks
from emulator.world.world import World
from protocol.messages import ValveCommand
from protocol.urdf import link_poses

from .conftest import Driver, scene_with

Q_SEED = np.radians(EmulatorConfig().initial_positions_deg)  # the emulator's boot posture
FK_TOL_M = 2e-3  # the solver's position tolerance (1 mm) plus margin
FK_TOL_RAD = math.radians(0.3)
GEOMETRY_TOL = 1e-9
REACHABLE_CABLE_POINTS = (1, 2, 3)  # where the default cable can be gripped


@pytest.fixture(scope="module")
def solver() -> WdlsSolver:
    return WdlsSolver(ArmKinematics.from_urdf())


def assert_reached(solver, robot, goal: np.ndarray) -> np.ndarray:
    result = solver.solve(goal, Q_SEED)
    assert result.success, result.reason
    names = [j.name for j in robot.arm_joints]
    tcp = link_poses(robot, dict(zip(names, result.q, strict=True)))["tcp"]
    assert np.linalg.norm(tcp[:3, 3] - goal[:3, 3]) < FK_TOL_M
    cos = (np.trace(tcp[:3, :3].T @ goal[:3, :3]) - 1) / 2
    assert math.acos(min(1.0, cos)) < FK_TOL_RAD
    for joint, q in zip(robot.arm_joints, result.q, strict=True):
        assert joint.lower <= q <= joint.upper, joint.name
    return result.q


def test_handle_grasp_pose_is_reachable(solver, robot, scene):
    assert_reached(solver, robot, tasks.handle_grasp_pose(scene))


@pytest.mark.parametrize("at", [*REACHABLE_CABLE_POINTS, 0.4])
def test_tool_over_cable_pose_is_reachable(solver, robot, scene, at):
    assert_reached(solver, robot, tasks.cable_grip_tcp_pose(scene, at))


def test_grasp_pose_geometry(scene):
    """TCP at the handle's centre, approach down the tool's axis, z along the bar."""
    grasp = tasks.handle_grasp_pose(scene)
    tool = geo.initial_tool_pose(scene)
    handle = (
        tool[:3, :3] @ np.array(scene.tool.handle.axis) / np.linalg.norm(scene.tool.handle.axis)
    )
    np.testing.assert_allclose(grasp[:3, 3], tool[:3, 3], atol=GEOMETRY_TOL)
    np.testing.assert_allclose(grasp[:3, 0], -tool[:3, 2], atol=GEOMETRY_TOL)
    assert abs(np.dot(grasp[:3, 0], handle)) < GEOMETRY_TOL
    assert abs(abs(np.dot(grasp[:3, 2], handle)) - 1.0) < GEOMETRY_TOL
    np.testing.assert_allclose(np.linalg.det(grasp[:3, :3]), 1.0, atol=GEOMETRY_TOL)


def test_seized_tool_jaws_lie_t_tool_beyond_the_tcp_along_the_approach(scene):
    """Paper eq. 5: holding the tool, the working point is T_tool further along x."""
    grasp = tasks.handle_grasp_pose(scene)
    tool = grasp @ tasks.canonical_tool_in_tcp(scene)
    centre, _ = geo.tool_grip(scene.tool, tool)
    expected = grasp[:3, 3] + scene.tool.length_mm / 1000 * grasp[:3, 0]
    np.testing.assert_allclose(centre, expected, atol=GEOMETRY_TOL)


@pytest.mark.parametrize("at", REACHABLE_CABLE_POINTS)
def test_cable_grip_pose_puts_the_tool_jaws_around_the_cable(scene, at):
    tcp = tasks.cable_grip_tcp_pose(scene, at)
    tool = tcp @ tasks.canonical_tool_in_tcp(scene)
    centre, travel = geo.tool_grip(scene.tool, tool)
    point, tangent = tasks.cable_point(scene, at)
    np.testing.assert_allclose(centre, point, atol=GEOMETRY_TOL)
    np.testing.assert_allclose(point, scene.cable.points_m[at], atol=GEOMETRY_TOL)
    assert abs(np.dot(travel, tangent)) < GEOMETRY_TOL  # fingers close across the cable
    assert abs(travel[2]) < GEOMETRY_TOL  # side by side, neither finger under the cable
    pitch = math.degrees(math.asin(-tcp[2, 0]))
    assert pitch == pytest.approx(tasks.CABLE_APPROACH_PITCH_DEG)


def test_tool_fingers_stay_above_the_seabed_at_the_cable(scene):
    tool = tasks.cable_grip_tool_pose(scene, 2)
    lowest = min(p.corners()[:, 2].min() for p in geo.tool_parts(scene.tool, tool, 0.0))
    assert lowest > scene.seabed_z_m


def test_grasp_and_cable_poses_need_the_same_wrist_roll(scene):
    """Both TCP z axes point left of the approach: no half-turn of the wrist between."""
    grasp, over_cable = tasks.handle_grasp_pose(scene), tasks.cable_grip_tcp_pose(scene, 2)
    for pose in (grasp, over_cable):
        heading = pose[:3, 0] * [1, 1, 0]
        assert np.dot(pose[:3, 2], np.cross([0, 0, 1], heading)) > 0


def test_cable_point_by_arc_length(scene):
    points = np.array(scene.cable.points_m)
    first = np.linalg.norm(points[1] - points[0])
    point, tangent = tasks.cable_point(scene, first / 2)
    np.testing.assert_allclose(point, (points[0] + points[1]) / 2, atol=GEOMETRY_TOL)
    np.testing.assert_allclose(tangent, (points[1] - points[0]) / first, atol=GEOMETRY_TOL)
    with pytest.raises(IndexError):
        tasks.cable_point(scene, len(points))
    with pytest.raises(TypeError):
        tasks.cable_point(scene, True)


@pytest.mark.parametrize("axis", [[1.0, 0.0, 0.0], [0.6, -0.8, 0.0]])
def test_another_handle_axis_keeps_the_task_consistent(solver, robot, axis):
    """The handle (and with it the tool's finger travel) turned about the tool's axis: the
    canonical poses still seize it and bring its jaws round the cable, and are reachable."""
    scene = scene_with({"tool.handle.axis": axis})
    grasp = tasks.handle_grasp_pose(scene)
    tcp = tasks.cable_grip_tcp_pose(scene, 2)
    for goal in (grasp, tcp):
        assert_reached(solver, robot, goal)
    world = World(scene, robot)
    driver = Driver(world)
    driver.seize(grasp)
    driver.run(2.5, tcp, jaw=ValveCommand.CLOSE, tool=ValveCommand.CLOSE)
    assert world.seized and world.cable_gripped
