"""HIL: the backend (this process) drives `uw3hil emulator` (another process) over the
remote bus, from six taps to the eq. 6 goal; stop and a dead emulator as an operator sees
them."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from backend.app import Backend
from backend.config import BackendConfig
from backend.control.faults import FaultCode
from backend.control.supervisor import Activity, Mode
from backend.errors import NotReady
from backend.kinematics import axis_angle_error
from backend.vision import Taps
from protocol.bus import open_bus
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.messages import ControllerStatus, JointPositions, JointVelocities
from rig.scenes import DEFAULT_OBJECT, as_taps, ideal_taps

pytestmark = pytest.mark.processes

GOAL_POSITION_TOLERANCE_M = 0.002
GOAL_ROTATION_TOLERANCE_DEG = 0.5
STILL_RAD = 5e-4  # resolver noise plus a little: "did not move" as the backend sees it


@pytest.fixture
def cameras() -> Cameras:
    return load_section("cameras", Cameras)


# The motion tests tolerate a starved process for longer than the default jitter budget,
# so a loaded CI machine cannot fault them; the kill test keeps the default.
TOLERANT = BackendConfig(feedback_jitter_budget_s=0.1)


@pytest.fixture
def backend(request, rig, cameras):
    config = getattr(request, "param", TOLERANT)
    backend = Backend(open_bus(rig.interface, rig.channel), config, cameras)
    backend.start()
    try:
        assert backend.wait(lambda b: b.state is not None and b.state.status is not None, 5.0)
        assert backend.enable(), backend.fault
        yield backend
    finally:
        backend.close()


def taps_for(cameras: Cameras, pose: np.ndarray) -> Taps:
    raw = ideal_taps(cameras, pose)
    return as_taps(raw)


def expected_goal(pose: np.ndarray, offset_m: float) -> np.ndarray:
    """Eq. 6 from the true object pose, written out here: back off along the approach."""
    goal = pose.copy()
    goal[:3, 3] = pose[:3, 3] - offset_m * pose[:3, 0]
    return goal


def plan_to_object(backend: Backend, cameras: Cameras):
    estimate = backend.estimate(taps_for(cameras, DEFAULT_OBJECT))
    backend.set_mode(Mode.ASSIST)
    return backend.plan(backend.target(estimate, holding_tool=False))


def test_taps_to_goal_ends_on_the_eq6_goal_without_limit_flags(backend, cameras):
    plan = plan_to_object(backend, cameras)
    backend.go()
    assert backend.wait(lambda b: b.activity == Activity.HOLD, plan.duration_s + 20)
    assert backend.fault is None
    tcp = backend.tcp_pose()
    goal = expected_goal(DEFAULT_OBJECT, backend.config.assist.approach_offset_mm / 1000)
    position_error = np.linalg.norm(tcp[:3, 3] - goal[:3, 3])
    rotation_error = math.degrees(np.linalg.norm(axis_angle_error(goal[:3, :3], tcp[:3, :3])))
    assert position_error < GOAL_POSITION_TOLERANCE_M
    assert rotation_error < GOAL_ROTATION_TOLERANCE_DEG
    status = backend.hardware.client.get(ControllerStatus)
    assert not any(status.at_min) and not any(status.at_max)


def test_stop_mid_motion_halts_and_nothing_resumes(backend, cameras):
    plan = plan_to_object(backend, cameras)
    backend.go()
    assert backend.wait(
        lambda b: b.supervisor.assist is not None and b.supervisor.assist.progress(b.clock()) > 0.3,
        plan.duration_s,
    )
    backend.stop()
    assert backend.activity == Activity.HOLD
    client = backend.hardware.client
    assert backend.wait(
        lambda b: not np.any(np.abs(client.get(JointVelocities).velocities) > 1e-3), 3.0
    )
    rest = backend.state.q.copy()
    backend.wait(lambda b: False, 2.0)
    assert np.allclose(backend.state.q, rest, atol=STILL_RAD), "the arm moved after the stop"
    with pytest.raises(NotReady, match="no pending plan"):
        backend.go()


@pytest.mark.parametrize("backend", [BackendConfig()], indirect=True)
def test_killing_the_emulator_faults_the_backend(rig, backend):
    rig.kill_emulator()
    assert backend.wait(lambda b: b.fault is not None, 2.0)
    assert backend.fault.code == FaultCode.STALE_FEEDBACK


def run_assist_cli(rig, taps: dict, tmp_path) -> tuple[int, dict]:
    """`uw3hil assist` as its own process on the rig's bus; its exit code and report."""
    taps_file = tmp_path / "taps.json"
    taps_file.write_text(json.dumps(taps))
    command = [sys.executable, "-m", "rig", "-q", "assist", str(taps_file)]
    tolerant = {"UW3HIL_BACKEND__FEEDBACK_JITTER_BUDGET_S": str(TOLERANT.feedback_jitter_budget_s)}
    result = subprocess.run(
        [*command, "-i", rig.interface, "-c", rig.channel],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **tolerant},
    )
    return result.returncode, json.loads(result.stdout)


def test_uw3hil_assist_cli_reaches_the_goal(rig, cameras, tmp_path):
    code, report = run_assist_cli(rig, ideal_taps(cameras, DEFAULT_OBJECT), tmp_path)
    assert code == 0, report
    assert report["result"] == "goal reached"
    assert report["final_position_error_mm"] < GOAL_POSITION_TOLERANCE_M * 1000


def test_uw3hil_assist_refuses_degenerate_taps_and_the_arm_stays(rig, cameras, tmp_path):
    raw = ideal_taps(cameras, DEFAULT_OBJECT)
    raw["left"]["x"] = raw["left"]["t"]  # X on T: no approach direction in this view
    watcher = rig.open_client()
    try:
        assert watcher.wait_for(lambda c: c.get(JointPositions) is not None, 2.0)
        before = watcher.get(JointPositions).positions
        code, report = run_assist_cli(rig, raw, tmp_path)
        assert code == 1
        assert report["result"] == "refused" and "X" in report["reason"]
        watcher.wait_for(lambda c: False, 0.2)
        after = watcher.get(JointPositions).positions
        assert np.allclose(after, before, atol=STILL_RAD)
    finally:
        watcher.close()
