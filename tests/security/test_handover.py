"""Finding 6: an operator who is jogging never loses control to the hand-over clock; a
takeover is an explicit, audited command that stops the holder's motion."""

from __future__ import annotations

import time
from collections.abc import Callable

from tests.backend.api.conftest import (
    Api,
    assert_ended_by,
    assert_problem,
    assert_stopped_for_good,
    start_assisted_motion,
    wait_for,
)

HANDOVER_TIMEOUT_S = 1.0
JOG_PERIOD_S = 0.1  # 10 Hz, as the page sends while a key is held
JOG = [0.05, 0, 0, 0, 0, 0]


def test_a_jogging_holder_keeps_control_past_the_timeout(make_api: Callable[..., Api]) -> None:
    api = make_api(handover_timeout_s=HANDOVER_TIMEOUT_S)
    api.ready("op", "teleop")
    assert api.ok("POST", "/control/request", "op2")["holder"] == "op"
    deadline = time.monotonic() + 4 * HANDOVER_TIMEOUT_S
    while time.monotonic() < deadline:
        assert api.teleop(JOG, "op").status_code == 200, "the jogging holder lost control"
        time.sleep(JOG_PERIOD_S)
    control = api.ok("GET", "/control", "viewer")
    assert control["holder"] == "op"
    assert control["handover_request"]["from"] == "op2"  # still asked, not granted
    # Once the holder lets go and stays silent, the request is granted as before.
    api.ok("POST", "/stop", "op")
    assert wait_for(lambda: api.ok("GET", "/control", "viewer")["holder"] == "op2", 10.0)


def test_a_takeover_is_explicit_audited_and_stops_the_motion(api: Api) -> None:
    motion = start_assisted_motion(api)
    taken = api.ok("POST", "/control/take-over", "op2")
    assert taken["holder"] == "op2"
    assert_stopped_for_good(api)
    assert_ended_by(api, motion, "control passed from op")
    entry = api.audit(limit=5)
    assert any(
        e["command"] == "control.take_over" and e["principal"] == "op2" and e["result"] == "ok"
        for e in entry
    ), entry
    assert_problem(api.teleop(JOG, "op"), 409, "not_in_control")


def test_a_viewer_cannot_take_over(api: Api) -> None:
    api.take_control("op")
    assert_problem(api.post("/control/take-over", "viewer"), 403, "forbidden")
    assert api.ok("GET", "/control", "viewer")["holder"] == "op"
