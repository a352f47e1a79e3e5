"""Finding 2: only the holder of the control lock changes the target; a new target drops
the pending plan; Go names the plan it confirms, and any other is refused."""

from __future__ import annotations

import time

import pytest

from tests.backend.api.conftest import Api, assert_problem, taps_of
from tests.backend.api.test_rest import FAR_OBJECT
from tests.frontend.test_page import OTHER_OBJECT

NOTHING_MOVES_S = 0.5


def assert_go_refused_and_still(api: Api, body: dict, status: int, kind: str) -> None:
    with api.rig.watch() as watch:
        assert_problem(api.post("/go", "op", json=body), status, kind)
        time.sleep(NOTHING_MOVES_S)
    watch.assert_still()


@pytest.fixture
def planned(api: Api) -> tuple[Api, dict]:
    api.ready("op", "assist")
    api.ok("POST", "/targets", "op", json=taps_of(api.rig))
    return api, api.ok("POST", "/plan", "op", json={})


@pytest.mark.parametrize(("method", "path"), [("POST", "/targets"), ("DELETE", "/targets/current")])
def test_an_operator_without_the_lock_cannot_change_the_target(
    planned: tuple[Api, dict], method: str, path: str
) -> None:
    api, _ = planned
    before = api.ok("GET", "/targets/current", "viewer")
    body = taps_of(api.rig) if method == "POST" else None
    assert_problem(api.request(method, path, "op2", json=body), 409, "not_in_control")
    assert api.ok("GET", "/targets/current", "viewer") == before
    assert api.state()["pending_plan"] is True  # the holder's plan is untouched


def test_a_new_target_drops_the_pending_plan(planned: tuple[Api, dict]) -> None:
    api, preview = planned
    api.ok("POST", "/targets", "op", json=taps_of(api.rig, FAR_OBJECT))
    assert api.state()["pending_plan"] is False
    assert_go_refused_and_still(api, {"plan_id": preview["plan_id"]}, 409, "not_ready")


def test_go_with_another_plans_id_is_refused(planned: tuple[Api, dict]) -> None:
    api, preview = planned
    other = "f" * 12 if preview["plan_id"] != "f" * 12 else "e" * 12
    assert_go_refused_and_still(api, {"plan_id": other}, 409, "stale_plan")
    assert preview["plan_id"] in api.audit(limit=1)[0]["detail"]


@pytest.mark.parametrize("body", [{}, {"plan_id": "short"}, None])
def test_go_without_a_plan_id_is_refused(planned: tuple[Api, dict], body: dict | None) -> None:
    api, _ = planned
    assert_go_refused_and_still(api, body, 422, "invalid")


def test_a_newer_preview_supersedes_the_one_shown(planned: tuple[Api, dict]) -> None:
    """A second preview (another page of the holder's, say, to another target) replaces
    the pending plan: Go with the first one's id is refused, with its own it runs."""
    api, first = planned
    api.ok("POST", "/targets", "op", json=taps_of(api.rig, OTHER_OBJECT))
    second = api.ok("POST", "/plan", "op", json={})
    assert second["plan_id"] != first["plan_id"]
    assert_go_refused_and_still(api, {"plan_id": first["plan_id"]}, 409, "stale_plan")
    api.ok("POST", "/go", "op", json={"plan_id": second["plan_id"]})
    api.ok("POST", "/stop", "op")
