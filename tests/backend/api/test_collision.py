"""A planned path into the tool's bucket is refused before anything moves, over REST: the
two solids, the clearance, where on the path and the stretch to draw red, with the
refused path projected for the page. Where the bucket is comes from the site (the
emulator's scene is the same site): the taps are the OpenCV projections of a known
object frame placed so that its goal lies past the bucket's wall."""

from __future__ import annotations

import time

import numpy as np

from protocol.site import SiteConfig, bucket_solids
from rig.scenes import DEFAULT_OBJECT

from .conftest import Api, assert_problem, taps_of

OFFSET_M = 0.150  # T_O of eq. 5 in protocol/rig.toml
NOTHING_MOVES_S = 0.3  # the arm is watched this long after the refusal
NO_PLAN = {"plan_id": "0" * 12}  # well-formed, and never previewed
GOAL_PAST_THE_WALL_M = (1.3, -0.75, -1.2)  # in the bucket's corner, past its -y wall


def object_past_the_wall() -> np.ndarray:
    """The default object's orientation, placed so that its goal (eq. 6) is there."""
    pose = DEFAULT_OBJECT.copy()
    pose[:3, 3] = np.array(GOAL_PAST_THE_WALL_M) + OFFSET_M * pose[:3, 0]
    return pose


def test_a_path_into_the_bucket_is_refused_naming_the_solids_and_nothing_moves(
    api: Api,
) -> None:
    api.ready("op", "assist")
    api.ok("POST", "/targets", json=taps_of(api.rig, object_past_the_wall()))
    with api.rig.watch() as watch:
        response = api.post("/plan", json={})
        body = assert_problem(response, 422, "collision")
        assert_problem(api.post("/go", json=NO_PLAN), 409, "not_ready")
        time.sleep(NOTHING_MOVES_S)
    watch.assert_still()
    assert api.state()["pending_plan"] is False
    collision = body["collision"]
    bucket = {s.name for s in bucket_solids(SiteConfig().bucket)}
    arm, other = collision["bodies"]
    assert other in bucket, collision["bodies"]
    assert arm in body["detail"] and other in body["detail"]  # named for the operator too
    assert collision["clearance_mm"] < collision["margin_mm"] == 30.0
    start, end = collision["stretch_s"]
    samples = [s["t_s"] for s in collision["samples"]]
    step = 0.05  # the stretch is found to this resolution; the check refuses conservatively
    assert 0.0 <= start <= collision["at_s"] + step and collision["at_s"] <= end
    assert end <= samples[-1] + step
    assert 0.0 < collision["fraction"] <= 1.0
    for side in ("left", "right"):  # one projected point per path sample, per view
        assert len(collision["path"][side]) == len(samples)
