"""The travel bound the path check rests on: no point of a solid moves further than
sum |dq_i| x its bound for joint i, against an obstacle or relative to another arm solid."""

import numpy as np
import pytest

from emulator.world.geometry import translation

from ...solid_oracles import to_base, to_frame
from .conftest import random_postures
from .oracle import BruteForce

TRIALS = 300
HELD = ("tool", "cylinder", (0.03, 0.4), translation([0.2, 0.0, 0.0]))


@pytest.mark.parametrize("holding", [False, True], ids=["empty jaw", "holding a tool"])
def test_no_point_travels_further_than_the_bound(holding, model, robot, kin):
    held = None
    if holding:
        name, shape, size, placement = HELD
        model.attach(shape, size, placement, name=name)
        held = HELD
    oracle = BruteForce(robot, [], held=held)
    weights = dict(zip(model.pairs, model.sweep_weights, strict=True))
    rng = np.random.default_rng(9)
    starts = random_postures(kin, rng, TRIALS)
    worst = 0.0
    for q in starts[: TRIALS // 2 if holding else TRIALS]:
        dq = rng.normal(scale=rng.choice([0.01, 0.3]), size=kin.n)
        jaw = float(rng.uniform(0, 0.05))
        before, after = oracle.poses(q, jaw), oracle.poses(q + dq, jaw)
        for (body, other), w in weights.items():
            points = oracle.solids[body].coarse
            if other in model.obstacles:  # travel in the base frame
                moved = to_base(after[body], points) - to_base(before[body], points)
            else:  # travel as seen from the other solid
                seen = [to_frame(p[other], to_base(p[body], points)) for p in (before, after)]
                moved = seen[1] - seen[0]
            travel = np.linalg.norm(moved, axis=1).max()
            bound = np.abs(dq) @ w
            assert travel <= bound + 1e-12, (body, other, q, dq)
            worst = max(worst, travel / bound if bound > 0 else 0.0)
    assert worst > 0.3  # the bound is not vacuous
