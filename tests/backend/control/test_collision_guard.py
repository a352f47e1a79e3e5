"""Tele-operation near obstacles, on the backend's loop against the emulated controller
(fake clock): a jog that folds the jaw back onto the ROV's frame is slowed and stopped
short of it, backing out is not held back, and a jog far from everything is untouched.

The clearances are judged by a brute-force oracle (densely sampled solid surfaces), not
by the model that guards the motion."""

from __future__ import annotations

import numpy as np

from emulator.config import EmulatorConfig
from tests.site_oracle import SAMPLING_M, distance_mm

# Shoulder up, elbow folded, wrist pitched back: the jaw 0.16 m in front of the ROV's
# frame; folding the elbow further (joint 3 toward its lower limit) brings it within
# 10 mm of it, inside the stop distance.
FOLDED_DEG = [0.0, -30.0, -110.0, -60.0, 0.0, 0.0]
INTO_FRAME = (0.0, 0.0, -0.1, 0.0, 0.0, 0.0)
OUT_OF_IT = (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
SAMPLING_MM = 1000 * SAMPLING_M  # the oracle's surface sampling resolution
JAW_AND_WRIST = ("jaw_left_finger", "jaw_right_finger", "wrist_roll_link")
LAG_MM = 3.0  # the hydraulics' lag may carry the arm a little past the commanded stop


def jog(loop, velocities, seconds, every=0.05) -> None:
    for _ in range(round(seconds / every)):
        loop.backend.teleop(velocities)
        loop.run(every)


def frame_clearance_mm(loop) -> float:
    """The jaw's and wrist's distance to the ROV's frame at the emulator's true joints."""
    return distance_mm(loop.q_true, JAW_AND_WRIST, "frame")


def test_a_jog_into_the_rov_frame_stops_short_and_backing_out_is_allowed(make_loop) -> None:
    loop = make_loop(emulator=EmulatorConfig(initial_positions_deg=FOLDED_DEG))
    stop_mm = loop.backend.config.collision.stop_clearance_mm
    loop.enable()
    start_mm = frame_clearance_mm(loop)
    assert start_mm > 100.0
    jog(loop, INTO_FRAME, 10.0)  # long enough to have reached the joint's limit at full speed
    loop.run(1.0)
    stopped_q = loop.q_true
    stopped_mm = frame_clearance_mm(loop)
    assert stopped_mm >= stop_mm - SAMPLING_MM - LAG_MM, f"stopped {stopped_mm:.0f} mm away"
    assert stopped_mm < 0.5 * start_mm, "the jog was not carried toward the frame"
    assert loop.node.world.truth()["contacts_begun"] == 0  # the emulator's world
    # The approach ended at rest: jogging on into it moves nothing at all; backing out
    # is not held back.
    assert not loop.node.plant.v.any()
    jog(loop, INTO_FRAME, 1.0)
    loop.run(1.0)
    np.testing.assert_array_equal(loop.q_true, stopped_q)
    jog(loop, OUT_OF_IT, 2.0)
    assert loop.q_true[2] - stopped_q[2] > 0.1, "backing out was held back"
    assert frame_clearance_mm(loop) > stopped_mm + 20.0


def test_a_jog_far_from_everything_is_not_slowed(make_loop) -> None:
    loop = make_loop()
    loop.enable()
    q0 = loop.q_true
    jog(loop, (0.0, 0.0, 0.0, 0.0, 0.0, 0.2), 2.0)  # the wrist roll, at the boot posture
    assert loop.backend.supervisor.clearance.scale == 1.0
    assert loop.q_true[5] - q0[5] > 0.3


def test_the_state_reports_the_nearest_solids_while_jogging(make_loop) -> None:
    loop = make_loop(emulator=EmulatorConfig(initial_positions_deg=FOLDED_DEG))
    loop.enable()
    assert loop.backend.supervisor.clearance_report is None  # not tele-operating
    loop.backend.teleop(INTO_FRAME)
    loop.run(0.05)
    report = loop.backend.supervisor.clearance_report
    assert report is not None and len(report["bodies"]) == 2
    assert report["distance_mm"] > 0 and 0.0 <= report["scale"] <= 1.0
