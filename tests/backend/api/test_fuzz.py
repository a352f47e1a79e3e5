"""Property-based fuzzing of every REST operation in the app's own OpenAPI description
(schemathesis, positive and negative examples), against the real emulator and backend.

Properties: no answer is a server error; a 200 conforms to its documented schema; every
error answer is the documented ``{"detail": str, "error": str}``; and the arm does only
what an accepted command allowed, judged by the emulator's true joint speeds sampled all
through the run.

What "the arm stays still" can honestly mean while the fuzzer may send anything,
e-stop, stop, enable, mode and small valid teleop velocities included (nothing is
excluded):

- the fuzzer is an operator who does *not* hold the control lock (``op2`` holds it, with
  a hand-over timeout far longer than the run, so asking cannot win it), or a viewer:
  then no motion command may take effect and the arm must not move at all. So that this
  means something, the arm is kept able to move: whenever the fuzzer's e-stop (which it
  may send) has latched the controller, the holder enables it again before the next
  example, and the mode stays teleop;
- the fuzzer holds the lock, with the controller enabled before every example: then
  valid teleop commands legitimately move the arm. "Still" cannot be asked for; what can
  is that no joint ever moves faster than the fastest teleop velocity the API accepted
  for it (read back from the audit log; up to the joint's limit if a ``go`` was
  accepted), and that the arm comes to rest by itself after the last command. Keeping
  the controller disabled instead is not possible without excluding ``/enable``.

Examples are derandomised (repeatable in CI) and not shrunk, to keep the run short.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.python.asgi import shutdown_lifespans
from schemathesis.specs.openapi.checks import response_schema_conformance

from backend.api.app import create_app
from protocol.messages import ControllerState

from .conftest import STILL_SPEED_RAD_S, Api, Rig, Watch

EXAMPLES_PER_OPERATION = 3  # per operation (about 30), generation mode and variant
HANDOVER_TIMEOUT_S = 300.0  # the largest allowed: a request never wins by waiting
DEADMAN_REST_TIMEOUT_S = 5.0
NOTHING_RESUMES_S = 1.0
# The arm may run this much over a commanded speed: the valve deadband compensation
# (2 % of the joint's top speed) and the plant's own rescaling of it.
SPEED_OVER_COMMAND = 1.05
SPEED_OVER_COMMAND_OF_MAX = 0.03

FUZZ_SETTINGS = settings(
    max_examples=EXAMPLES_PER_OPERATION,
    deadline=None,
    database=None,
    derandomize=True,
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=list(HealthCheck),
)


def is_problem(body: Any) -> bool:
    """``{"detail": str, "error": kind}``, and for refused taps at most the documented
    ``redo``: the taps to place again."""
    return (
        isinstance(body, dict)
        and set(body) - {"redo"} == {"detail", "error"}
        and isinstance(body["detail"], str)
        and bool(body["detail"])
        and isinstance(body["error"], str)
        and ("redo" not in body or (body["error"] == "degenerate_taps" and is_redo(body["redo"])))
    )


def is_redo(redo: Any) -> bool:
    return isinstance(redo, list) and all(
        isinstance(r, dict)
        and set(r) == {"camera", "tap"}
        and r["camera"] in ("left", "right")
        and r["tap"] in ("t", "x", "y")
        for r in redo
    )


def check(case: Any, response: Any) -> None:
    """The fuzz's checks on one answer."""
    assert response.status_code < 500, (
        f"{case.method} {case.formatted_path}: {response.status_code} {response.text[:300]}"
    )
    if response.status_code >= 400:
        assert is_problem(response.json()), (case.method, case.path, response.text[:300])
    case.validate_response(response, checks=[not_a_server_error, response_schema_conformance])


def without_prefix_items(schema: Any) -> Any:
    """The same JSON schema with each homogeneous tuple (``prefixItems`` of equal items,
    as pydantic writes ``tuple[float, float]``) as ``items`` of that one schema; the
    length bounds stay. Equivalent, and it sidesteps schemathesis refusing ``prefixItems``
    inside a response's ``items`` as an invalid schema object (its issue #3842)."""
    if isinstance(schema, list):
        return [without_prefix_items(s) for s in schema]
    if not isinstance(schema, dict):
        return schema
    out = {k: without_prefix_items(v) for k, v in schema.items()}
    prefix = out.get("prefixItems")
    if prefix and "items" not in out and all(p == prefix[0] for p in prefix):
        del out["prefixItems"]
        out["items"] = prefix[0]
        assert out.get("minItems") == out.get("maxItems") == len(prefix), out
    return out


def fuzz(
    api: Api,
    who: str,
    restore: Callable[[], None],
    modes: tuple[GenerationMode, ...] = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE),
    skip: tuple[str, ...] = (),
) -> tuple[Watch, dict[tuple[str, str, int], int]]:
    """EXAMPLES_PER_OPERATION examples of every operation in each of ``modes``, as
    ``who``; ``restore`` runs before each example. The true arm is watched throughout;
    the statuses, counted. Operations whose path ends in one of ``skip`` are left out."""
    app = create_app(api.station)
    document = without_prefix_items(api.get("/openapi.json", "viewer").json())
    schema = schemathesis.openapi.from_dict(document)
    operations = [result.ok() for result in schema.get_all_operations()]
    operations = [op for op in operations if not op.path.endswith(skip or ("\0",))]
    statuses: dict[tuple[str, str, int], int] = {}

    def example(case: Any) -> None:
        restore()
        response = case.call(app=app)
        key = (case.method, case.path, response.status_code)
        statuses[key] = statuses.get(key, 0) + 1
        check(case, response)

    try:
        with api.rig.watch() as watch:
            for mode, operation in itertools.product(modes, operations):
                strategy = operation.as_strategy(generation_mode=mode, headers=api.headers(who))
                try:
                    FUZZ_SETTINGS(given(case=strategy)(example))()
                except Unsatisfiable:
                    # Nothing to get wrong in this operation's request (no parameters,
                    # no body): schemathesis has no negative example to offer.
                    assert mode == GenerationMode.NEGATIVE, operation.label
    finally:
        shutdown_lifespans()  # the app's lifespan that schemathesis' client started
    return watch, statuses


def keep_enabled(api: Api, holder: str) -> Callable[[], None]:
    """Before each example: the controller enabled (again, after a fuzzed e-stop)."""

    def restore() -> None:
        if api.rig.controller_state() != ControllerState.ENABLED:
            api.enable(holder)

    return restore


@pytest.fixture
def fuzz_api(make_api: Callable[..., Api]) -> Iterator[Api]:
    api = make_api(handover_timeout_s=HANDOVER_TIMEOUT_S)
    yield api
    api.ok("POST", "/stop", "viewer", json={})


@pytest.mark.parametrize("who", ["op", "viewer"])
def test_fuzz_without_the_lock_never_moves_the_arm(fuzz_api: Api, who: str) -> None:
    api = fuzz_api
    api.ready("op2", "teleop")
    # A viewer's malformed requests meet the same validation as an operator's: positive
    # examples (which reach the role check) are what tells the roles apart.
    modes = (
        (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
        if who == "op"
        else (GenerationMode.POSITIVE,)
    )
    # Taking control over is what an operator may do without the lock, on purpose (it
    # stops the holder's motion and is audited: tests/security/test_handover.py).
    watch, statuses = fuzz(api, who, keep_enabled(api, "op2"), modes, skip=("/take-over",))
    watch.assert_still()
    assert api.ok("GET", "/control", "viewer")["holder"] == "op2"
    assert api.state()["mode"] == "teleop"
    # The fuzz reached the motion commands and they were refused for the lock or the role.
    refused = 409 if who == "op" else 403
    assert statuses.get(("POST", "/api/v1/teleop", refused), 0) > 0, statuses
    assert not [k for k in statuses if k[1] == "/api/v1/teleop" and k[2] == 200]


def accepted_speed_bound(api: Api) -> np.ndarray:
    """Per joint: the fastest teleop speed the API accepted (from the audit), or the
    joint's limit if an assisted motion was started."""
    limits = np.array([j["max_velocity_rad_s"] for j in api.state()["joints"]])
    entries = [e for e in api.audit() if e["result"] == "ok"]
    if any(e["command"] == "go" for e in entries):
        return limits
    commanded = [
        np.abs(e["params"]["velocities_rad_s"]) for e in entries if e["command"] == "teleop"
    ]
    fastest = np.max(commanded, axis=0) if commanded else np.zeros(6)
    return fastest * SPEED_OVER_COMMAND + SPEED_OVER_COMMAND_OF_MAX * limits + STILL_SPEED_RAD_S


def test_fuzz_in_control_moves_the_arm_only_as_commanded(fuzz_api: Api) -> None:
    api = fuzz_api
    api.ready("op", "teleop")
    rig: Rig = api.rig

    def restore() -> None:
        if api.station.control.holder is None or api.station.control.holder.name != "op":
            api.take_control("op")
        if rig.controller_state() != ControllerState.ENABLED:
            api.enable("op")

    watch, statuses = fuzz(api, "op", restore)
    bound = accepted_speed_bound(api)
    assert np.all(watch.max_joint_speed <= bound), (
        f"true joint speeds {np.round(watch.max_joint_speed, 4)} exceed what was accepted "
        f"{np.round(bound, 4)}"
    )
    # After the last command the arm stops by itself (the deadman) and stays stopped.
    assert rig.wait_at_rest(DEADMAN_REST_TIMEOUT_S), f"the arm keeps moving: {rig.v()}"
    q = rig.q()
    time.sleep(NOTHING_RESUMES_S)
    assert rig.at_rest() and np.allclose(rig.q(), q, atol=1e-4), "the arm moved again"
    assert statuses.get(("POST", "/api/v1/teleop", 422), 0) > 0, statuses


def test_the_openapi_documents_the_error_answers(api: Api) -> None:
    document = api.get("/openapi.json", "viewer").json()
    for path, item in document["paths"].items():
        for method, operation in item.items():
            if path.endswith("/health"):
                continue
            responses = operation["responses"]
            for status in ("401", "422"):
                schema = responses[status]["content"]["application/json"]["schema"]
                assert schema == {"$ref": "#/components/schemas/Problem"}, (method, path)


def test_the_openapi_describes_every_endpoint_of_docs_api(api: Api) -> None:
    paths = api.get("/openapi.json", "viewer").json()["paths"]
    documented = {
        ("get", "/health"), ("get", "/state"), ("get", "/events"), ("get", "/cameras"),
        ("get", "/cameras/{camera}/frame.jpg"), ("post", "/vision/epipolar"),
        ("post", "/vision/snap"),
        ("post", "/targets"), ("get", "/targets/current"), ("delete", "/targets/current"),
        ("post", "/plan"), ("post", "/go"), ("post", "/stop"), ("post", "/estop"),
        ("post", "/enable"), ("put", "/mode"), ("put", "/tool-possession"),
        ("post", "/teleop"), ("get", "/control"), ("post", "/control/acquire"),
        ("post", "/control/release"), ("post", "/control/request"),
        ("post", "/control/deny"), ("post", "/control/take-over"), ("get", "/audit"),
    }  # fmt: skip
    described = {
        (method, path.removeprefix("/api/v1")) for path, item in paths.items() for method in item
    }
    assert documented <= described, documented - described
