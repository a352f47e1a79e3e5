"""Plans refused for what they would hit, on the backend's loop against the emulated
controller (fake clock): a goal under the seabed, a posture folding the wrist back onto
the forearm. Each refusal names the solids, nothing moves, and the emulator's world
counts no contact."""

from __future__ import annotations

import numpy as np
import pytest

from backend.assist import Target
from backend.control.supervisor import Mode
from backend.errors import PathCollision

STILL_RAD = 1e-4
# The jaw pointing down 0.1 m ahead of the boot posture's reach, 10 mm under the seabed.
UNDER_THE_SEABED_M = (1.1, 0.1, -1.61)
DOWNWARD_DEG = [0.0, 80.0, -60.0, 40.0, 0.0, 0.0]  # only its orientation is used
# Postures whose wrist yaw link folds back within 20 mm of the forearm: their TCP poses
# as goals, which the IK reaches the same way from the boot posture. The path to the
# second crosses the margin a little after the check's bound first stops it.
FOLDED_WRIST_DEG = {
    "elbow bent": [28.0, 23.0, -105.0, 46.0, -62.0, 0.0],
    "stretched, pitched down": [-8.6, 63.0, -7.8, -48.8, -50.1, 24.1],
}


def refused_plan(loop, goal: np.ndarray) -> PathCollision:
    loop.enable()
    loop.backend.set_mode(Mode.ASSIST)
    loop.run(0.2)
    q0 = loop.q_true
    with pytest.raises(PathCollision) as refused:
        loop.backend.plan(Target(None, False, 0.0, goal))
    loop.run(1.0)
    assert np.abs(loop.q_true - q0).max() < STILL_RAD, "the arm moved"
    assert loop.backend.supervisor.pending_plan is None
    assert loop.node.world.truth()["contacts_begun"] == 0  # the emulator's world
    return refused.value


def test_a_goal_under_the_seabed_is_refused(loop) -> None:
    goal = loop.backend.kinematics.fk(np.radians(DOWNWARD_DEG))
    goal[:3, 3] = UNDER_THE_SEABED_M
    refusal = refused_plan(loop, goal)
    assert refusal.collision["bodies"][1] == "seabed"
    assert refusal.collision["clearance_mm"] <= 0.0  # it would go into it
    assert "seabed" in str(refusal)


@pytest.mark.parametrize("posture", FOLDED_WRIST_DEG.values(), ids=FOLDED_WRIST_DEG.keys())
def test_a_posture_folding_the_wrist_onto_the_forearm_is_refused(loop, posture) -> None:
    goal = loop.backend.kinematics.fk(np.radians(posture))
    refusal = refused_plan(loop, goal)
    arm = set(loop.backend.site.loop.bodies)
    a, b = refusal.collision["bodies"]
    assert a in arm and b in arm, "two of the arm's own solids"
    margin = loop.backend.config.collision.self_clearance_mm
    assert refusal.collision["margin_mm"] == margin
    assert refusal.collision["clearance_mm"] < margin, "it names how near it would come"
