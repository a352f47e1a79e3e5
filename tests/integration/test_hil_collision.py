"""HIL, collision-aware motion: the backend (this process) against `uw3hil emulator` (its
own process) over the remote bus, judged from the emulator's truth: its joint angles,
measured against the site by sampled solid surfaces (`tests.site_oracle`), and its
count of contacts.

- a jog that folds the jaw back onto the ROV's frame stops short of it, with no contact,
  and backing out of it is allowed;
- an assisted goal past the bucket's wall is refused before anything moves, naming the
  two solids.
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.app import Backend
from backend.config import BackendConfig
from backend.control.supervisor import Mode
from backend.errors import PathCollision
from protocol.bus import open_bus
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.site import SiteConfig, bucket_solids
from rig.processes import RigOptions, running_rig
from rig.scenes import DEFAULT_OBJECT, as_taps, ideal_taps
from tests.site_oracle import SAMPLING_M, distance_mm

pytestmark = [pytest.mark.processes, pytest.mark.hil]

FOLDED_DEG = "[0.0, -30.0, -110.0, -60.0, 0.0, 0.0]"  # the jaw 0.16 m before the ROV frame
INTO_FRAME = (0.0, 0.0, -0.1, 0.0, 0.0, 0.0)  # folding the elbow on: within 10 mm of it
OUT_OF_IT = (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
JAW_AND_WRIST = ("jaw_left_finger", "jaw_right_finger", "wrist_roll_link")
JOG_PERIOD_S = 0.05  # as the page sends while a button is held
LAG_MM = 3.0  # the hydraulics' lag may carry the arm a little past the commanded stop
STILL_RAD = 2e-3
OFFSET_M = 0.150  # T_O of eq. 5 in protocol/rig.toml
GOAL_PAST_THE_WALL_M = (1.3, -0.75, -1.2)  # in the bucket's corner, past its -y wall
# A loaded CI machine must not fault these for a late frame: they are about collisions.
TOLERANT = BackendConfig(feedback_jitter_budget_s=0.1)


@pytest.fixture
def cameras() -> Cameras:
    return load_section("cameras", Cameras)


def backend_on(rig, cameras: Cameras) -> Backend:
    backend = Backend(open_bus(rig.interface, rig.channel), TOLERANT, cameras)
    backend.start()
    assert backend.wait(lambda b: b.state is not None and b.state.status is not None, 10.0)
    assert backend.enable(), backend.fault
    return backend


def jog(backend: Backend, velocities, seconds: float) -> None:
    for _ in range(round(seconds / JOG_PERIOD_S)):
        backend.teleop(velocities)
        backend.wait(lambda b: False, JOG_PERIOD_S)


def truth_q(rig) -> np.ndarray:
    return np.array(rig.truth()["joints_rad"])


def contacts(rig) -> int:
    return rig.truth()["world"]["contacts_begun"]


def settle(backend: Backend, seconds: float = 1.5) -> None:
    backend.wait(lambda b: False, seconds)


def test_a_jog_into_the_rov_frame_stops_short_without_contact_and_backs_out(cameras) -> None:
    settings = {"UW3HIL_EMULATOR__INITIAL_POSITIONS_DEG": FOLDED_DEG}
    with running_rig(RigOptions(settings=settings)) as rig:
        backend = backend_on(rig, cameras)
        try:
            stop_mm = backend.config.collision.stop_clearance_mm
            start_mm = distance_mm(truth_q(rig), JAW_AND_WRIST, "frame")
            assert start_mm > 100.0
            jog(backend, INTO_FRAME, 10.0)  # at full speed: 10 mm from it in 3 s
            settle(backend)
            stopped = truth_q(rig)
            stopped_mm = distance_mm(stopped, JAW_AND_WRIST, "frame")
            assert stopped_mm >= stop_mm - 1000 * SAMPLING_M - LAG_MM, f"{stopped_mm:.0f} mm"
            assert stopped_mm < 0.5 * start_mm, "the jog was not carried toward the frame"
            assert contacts(rig) == 0
            jog(backend, INTO_FRAME, 1.0)  # on into it: nothing moves
            settle(backend)
            assert np.abs(truth_q(rig) - stopped).max() < STILL_RAD
            jog(backend, OUT_OF_IT, 2.0)  # backing out is not held back
            settle(backend)
            assert truth_q(rig)[2] - stopped[2] > 0.1, "backing out was held back"
            assert contacts(rig) == 0
        finally:
            backend.close()


def test_an_assisted_goal_past_the_bucket_wall_is_refused_before_any_motion(cameras) -> None:
    with running_rig(RigOptions()) as rig:
        backend = backend_on(rig, cameras)
        try:
            pose = DEFAULT_OBJECT.copy()
            pose[:3, 3] = np.array(GOAL_PAST_THE_WALL_M) + OFFSET_M * pose[:3, 0]
            estimate = backend.estimate(as_taps(ideal_taps(cameras, pose)))
            backend.set_mode(Mode.ASSIST)
            before = truth_q(rig)
            with pytest.raises(PathCollision) as refused:
                backend.plan(backend.target(estimate, holding_tool=False))
            bodies = refused.value.collision["bodies"]
            assert bodies[1] in {s.name for s in bucket_solids(SiteConfig().bucket)}, bodies
            assert bodies[0] in str(refused.value) and bodies[1] in str(refused.value)
            assert backend.supervisor.pending_plan is None
            settle(backend)
            assert np.abs(truth_q(rig) - before).max() < STILL_RAD
            assert contacts(rig) == 0
        finally:
            backend.close()
