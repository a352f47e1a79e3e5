"""The REST API of docs/api.md against a real emulator and backend: who may do what, the
control lock, estimation, planning and motion, bad input, the audit and a dead bus.

What the arm really did is read from the emulator (`Rig.q`, `Rig.v`, `Rig.watch`), never
from the API under test. Taps come from `rig.scenes.ideal_taps` (OpenCV projections of a
known object pose), so estimates, overlays and epipolar curves are checked against an
independent oracle rather than against the backend's own camera model.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import cv2
import numpy as np
import pytest
from pydantic import TypeAdapter
from scipy.spatial.transform import Rotation

from backend.api.state_models import AuditEntryOut, EventOut, StateOut
from backend.control.supervisor import Activity
from backend.vision.stream import StreamFrame
from protocol.messages import ControllerState
from rig.scenes import DEFAULT_OBJECT, project

from ..vision import rendered
from .conftest import (
    MOVED_RAD,
    MOVING_SPEED_RAD_S,
    TOKENS,
    UNKNOWN_TOKEN,
    Api,
    Rig,
    api_config,
    assert_ended_by,
    assert_problem,
    assert_stopped_for_good,
    open_api,
    start_assisted_motion,
    starved,
    taps_of,
    truth_tcp,
    wait_for,
)

POSITION_TOLERANCE_M = 1e-3  # the estimate of DEFAULT_OBJECT from ideal taps
ROTATION_TOLERANCE_DEG = 0.1
PIXEL_TOLERANCE_PX = 0.5  # overlays against OpenCV's projection of the same point
EPIPOLAR_TOLERANCE_PX = 1.0  # the true point's distance from its epipolar curve
SNAP_TOLERANCE_PX = 1.5  # a snapped point to the true edge (as tests/backend/vision/test_snap.py)
TCP_TOLERANCE_M = 1e-3  # a preview's first sample against the TCP at rest
GOAL_TOLERANCE_M = 3e-3  # the arm at the end of a motion (goal tolerance 2 mm + estimate)
OFFSET_M = 0.150  # T_O of eq. 5 in protocol/rig.toml
TOOL_LENGTH_M = 0.300  # T_tool of eq. 5

MOTION_ATTEMPTS = 3
TELEOP_PERIOD_S = 0.1  # 10 Hz, above the documented 5 Hz
TELEOP_SPEED_RAD_S = 0.1  # joint 1, well inside its 0.262 rad/s limit

ZERO = [0.0] * 6
NO_PLAN = {"plan_id": "0" * 12}  # well-formed, and never previewed
# The default object's orientation 2.5 m from the shoulder (the arm reaches 2.05 m), where
# the cameras still fix it well enough for the estimate to be accepted.
FAR_OBJECT = DEFAULT_OBJECT.copy()
FAR_OBJECT[:3, 3] = (2.3, 0.2, -1.3)


def eq6_goal(pose: np.ndarray, offset_m: float = OFFSET_M) -> np.ndarray:
    """Eq. 6 written out from the true object pose: back off along the approach axis."""
    return pose[:3, 3] - offset_m * pose[:3, 0]


def rotation_error_deg(quaternion_xyzw: list[float], matrix: np.ndarray) -> float:
    difference = Rotation.from_quat(quaternion_xyzw) * Rotation.from_matrix(matrix).inv()
    return math.degrees(difference.magnitude())


def distance_to_polyline(point: np.ndarray, polyline: np.ndarray) -> float:
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", point - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - point, axis=1)))


def teleop_for(api: Api, seconds: float, who: str = "op") -> list[int]:
    """Joint 1 at TELEOP_SPEED_RAD_S, repeated at 10 Hz; the status codes."""
    codes = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        codes.append(api.teleop([TELEOP_SPEED_RAD_S, 0, 0, 0, 0, 0], who).status_code)
        time.sleep(TELEOP_PERIOD_S)
    return codes


# -- health, state, reading ------------------------------------------------------------------


def test_health_needs_no_token_and_tells_nothing_about_the_arm(api: Api) -> None:
    response = api.get("/health", who=None)
    assert response.status_code == 200
    assert response.json() == {"status": "ok", "link": "ok", "loop": "running"}


STATE_KEYS = {
    "controller",
    "joints",
    "gripper",
    "tcp",
    "mode",
    "activity",
    "holding_tool",
    "fault",
    "hint",
    "motion",
    "pending_plan",
    "last_result",
    "link",
    "loop",
    "cameras",
    "control",
    "events",
}
JOINT_KEYS = {
    "name",
    "position_rad",
    "velocity_rad_s",
    "lower_rad",
    "upper_rad",
    "soft_lower_rad",
    "soft_upper_rad",
    "max_velocity_rad_s",
    "at_limit",
}


def test_state_has_the_documented_fields_and_the_true_joints(api: Api) -> None:
    state = api.state()
    assert set(state) >= STATE_KEYS
    assert {"state", "mode", "fault_code"} <= set(state["controller"])
    assert state["controller"]["state"] == api.rig.controller_state().name
    assert [set(j) >= JOINT_KEYS for j in state["joints"]] == [True] * 6
    positions = [j["position_rad"] for j in state["joints"]]
    assert np.allclose(positions, api.rig.q(), atol=1e-3), "the joints are not the arm's"
    assert {"jaw_opening_m", "jaw_state", "tool_state"} <= set(state["gripper"])
    tcp = state["tcp"]
    assert np.allclose(tcp["position_m"], truth_tcp(api.rig)[:3, 3], atol=TCP_TOLERANCE_M)
    assert len(tcp["quaternion_xyzw"]) == 4
    assert state["mode"] == "teleop" and state["activity"] == "hold"
    assert state["link"]["status"] == "ok" and state["link"]["feedback_age_ms"] is not None
    assert {"rate_hz", "jitter_ms_p99", "overruns"} <= set(state["loop"])
    for side in ("left", "right"):
        assert {"status", "age_ms", "sequence"} <= set(state["cameras"][side])
    assert state["control"]["holder"] is None
    assert state["hint"] is None or isinstance(state["hint"], str)


def test_state_has_its_time_the_rejected_frames_and_the_last_events(api: Api) -> None:
    before = time.time()
    state = api.state()
    assert before - 1.0 <= state["time"] <= time.time() + 1.0
    rejected = state["controller"]["rejected_frames"]
    assert rejected and all(isinstance(n, int) and n >= 0 for n in rejected.values())
    assert isinstance(state["events"], list) and len(state["events"]) <= 8


def test_state_events_and_audit_are_the_documents_the_openapi_describes(api: Api) -> None:
    """Validated against the models the OpenAPI document gives (extra fields refused): a
    fresh station, then in control and enabled, and with a latched fault."""
    StateOut.model_validate(api.state())
    api.ready("op", "teleop")
    StateOut.model_validate(api.state())
    api.ok("POST", "/estop", "op")
    faulted = api.wait_state(lambda s: s["fault"] is not None, 5.0)
    assert StateOut.model_validate(faulted).fault_code == "controller_latched"
    events = TypeAdapter(list[EventOut]).validate_python(api.ok("GET", "/events", "viewer"))
    faults = [e for e in events if e.kind == "fault"]
    assert [e.code for e in faults] == ["controller_latched"], "a fault event carries its code"
    assert all(e.code is None for e in events if e.kind != "fault")
    entries = TypeAdapter(list[AuditEntryOut]).validate_python(api.audit())
    assert entries and {e.command for e in entries} >= {"enable", "estop"}


def test_events_are_the_supervisors(api: Api) -> None:
    api.ready("op", "assist")
    events = api.ok("GET", "/events", "viewer")
    assert all({"time_s", "kind", "text"} <= set(e) for e in events)
    assert [e["kind"] for e in events][-3:] == ["enable", "enabled", "switch"]
    assert events[-1]["text"] == "mode assist"


def test_cameras_are_the_rigs_calibration(api: Api) -> None:
    cameras = api.ok("GET", "/cameras", "viewer")
    for side in ("left", "right"):
        expected = getattr(api.rig.cameras, side).model_dump(mode="json", exclude={"source"})
        got = cameras[side]
        assert {k: got[k] for k in expected} == expected
        assert "source" not in got  # a camera's URL may carry its password
        assert got["stream"]["status"] == "off"  # streams are not enabled on this rig


def test_a_frame_without_a_stream_is_refused_not_faked(api: Api) -> None:
    response = api.get("/cameras/left/frame.jpg", "viewer")
    assert response.status_code == 409 and response.json()["error"] == "not_ready"
    assert_problem(api.get("/cameras/middle/frame.jpg", "viewer"), 422, "invalid")


def test_control_of_a_free_lock(api: Api) -> None:
    assert api.ok("GET", "/control", "viewer") == {
        "holder": None,
        "holder_role": None,
        "since_s": None,
        "handover_request": None,
    }


# -- refusals: one station for the class, in control, enabled, teleop, with a target ---------
#
# Every test here must leave that station as it found it (each checks so), which is the
# property under test anyway: a refused command changes nothing. Sharing it keeps the
# many cases cheap.

SETTLE_S = 0.1  # after a refused motion command: time for a wrongly accepted one to show


@pytest.fixture(scope="class")
def ready(rig: Rig, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    """``op`` in control, the controller enabled, mode teleop, DEFAULT_OBJECT the target."""
    rig.reset()
    with open_api(rig, api_config(tmp_path_factory.mktemp("ready"))) as api:
        api.ready("op", "teleop")
        api.ok("POST", "/targets", json=taps_of(rig))
        yield api
    rig.backend.stop("test teardown")


def assert_unchanged(api: Api, target: dict) -> None:
    state = api.state()
    assert (state["mode"], state["holding_tool"], state["activity"]) == ("teleop", False, "hold")
    assert state["controller"]["state"] == "ENABLED"
    assert state["control"]["holder"] == "op" and state["control"]["handover_request"] is None
    assert api.ok("GET", "/targets/current", "viewer") == target


ENDPOINTS: list[tuple[str, str, dict | None]] = [
    ("GET", "/state", None),
    ("GET", "/events", None),
    ("GET", "/cameras", None),
    ("GET", "/cameras/left/frame.jpg", None),
    ("POST", "/vision/epipolar", {"camera": "left", "pixel": [320.0, 240.0]}),
    ("POST", "/vision/snap", {"camera": "left", "pixel": [320.0, 240.0]}),
    ("POST", "/targets", {}),
    ("GET", "/targets/current", None),
    ("DELETE", "/targets/current", None),
    ("POST", "/plan", {}),
    ("POST", "/go", NO_PLAN),
    ("POST", "/stop", {}),
    ("POST", "/estop", {}),
    ("POST", "/enable", {}),
    ("PUT", "/mode", {"mode": "assist"}),
    ("PUT", "/tool-possession", {"holding_tool": True}),
    ("POST", "/teleop", {"velocities_rad_s": [0.1, 0, 0, 0, 0, 0]}),
    ("GET", "/control", None),
    ("POST", "/control/acquire", {}),
    ("POST", "/control/release", {}),
    ("POST", "/control/request", {}),
    ("POST", "/control/deny", {}),
    ("GET", "/audit", None),
]
TELEOP = ("POST", "/teleop", {"velocities_rad_s": [0.1, 0, 0, 0, 0, 0]})
MOTION_COMMANDS: list[tuple[str, str, dict | None]] = [
    TELEOP,
    ("POST", "/go", NO_PLAN),
    ("POST", "/plan", {}),
    ("PUT", "/mode", {"mode": "assist"}),
    ("POST", "/enable", {}),
    ("PUT", "/tool-possession", {"holding_tool": True}),
]


def ids(cases: list[tuple[str, str, Any]]) -> list[str]:
    return [f"{method} {path}" for method, path, *_ in cases]


JSON = {"content-type": "application/json"}


def bad(name: str, request: str, kwargs: dict, answer: str, says: str) -> Any:
    """One bad request: ``"POST /teleop"``, httpx kwargs, ``"422 invalid"``, and a text the
    answer's detail must contain (what was wrong, or what is allowed)."""
    method, path = request.split()
    status, error = answer.split()
    return pytest.param(method, path, kwargs, int(status), error, says, id=name)


def raw(text: bytes) -> dict:
    return {"content": text}


TAP = {"t": [1, 2], "x": [3, 4], "y": [5, 6]}
# fmt: off
BAD_INPUT = [
    bad("malformed-json", "POST /teleop", raw(b'{"velocities_rad_s": [0.1, 0'), "422 invalid",
        "not valid JSON"),
    bad("not-an-object", "POST /teleop", raw(b"[0.1, 0, 0, 0, 0, 0]"), "422 invalid", "body"),
    bad("nan", "POST /teleop", raw(b'{"velocities_rad_s": [NaN, 0, 0, 0, 0, 0]}'),
        "422 invalid", "velocities_rad_s.0"),
    bad("infinity", "POST /teleop", raw(b'{"velocities_rad_s": [0, Infinity, 0, 0, 0, 0]}'),
        "422 invalid", "velocities_rad_s.1"),
    bad("overflow", "POST /teleop", raw(b'{"velocities_rad_s": [0, 0, 1e999, 0, 0, 0]}'),
        "422 invalid", "velocities_rad_s.2"),
    bad("over-the-limit", "POST /teleop", {"json": {"velocities_rad_s": [0, 0.3, 0, 0, 0, 0]}},
        "422 invalid", "joint 2 (shoulder_pitch): 0.300 rad/s exceeds its limit 0.262 rad/s"),
    bad("negative-over-the-limit", "POST /teleop",
        {"json": {"velocities_rad_s": [0, 0, 0, 0, 0, -1.1]}}, "422 invalid",
        "joint 6 (wrist_roll): -1.100 rad/s exceeds its limit 1.047 rad/s"),
    bad("five-joints", "POST /teleop", {"json": {"velocities_rad_s": [0.1, 0, 0, 0, 0]}},
        "422 invalid", "velocities_rad_s"),
    bad("seven-joints", "POST /teleop", {"json": {"velocities_rad_s": [0.1, 0, 0, 0, 0, 0, 0]}},
        "422 invalid", "velocities_rad_s"),
    bad("wrong-type", "POST /teleop", {"json": {"velocities_rad_s": "fast"}}, "422 invalid",
        "velocities_rad_s"),
    bad("null-velocity", "POST /teleop", {"json": {"velocities_rad_s": [None, 0, 0, 0, 0, 0]}},
        "422 invalid", "velocities_rad_s.0"),
    bad("bad-valve", "POST /teleop", {"json": {"velocities_rad_s": ZERO, "jaw": "wiggle"}},
        "422 invalid", "jaw"),
    bad("unknown-field", "POST /teleop", {"json": {"velocities_rad_s": ZERO, "boost": True}},
        "422 invalid", "boost"),
    bad("missing-field", "POST /teleop", {"json": {"jaw": "open"}}, "422 invalid",
        "velocities_rad_s"),
    bad("mode-unknown", "PUT /mode", {"json": {"mode": "TELEOP"}}, "422 invalid", "'assist'"),
    bad("mode-missing", "PUT /mode", {"json": {}}, "422 invalid", "mode"),
    bad("mode-extra", "PUT /mode", {"json": {"mode": "assist", "now": 1}}, "422 invalid", "now"),
    bad("tool-missing", "PUT /tool-possession", {"json": {}}, "422 invalid", "holding_tool"),
    bad("tool-wrong-type", "PUT /tool-possession", {"json": {"holding_tool": [True]}},
        "422 invalid", "holding_tool"),
    bad("plan-in-teleop", "POST /plan", {"json": {}}, "409 wrong_mode", "assist"),
    bad("plan-extra", "POST /plan", {"json": {"target": 1}}, "422 invalid", "target"),
    bad("go-without-plan", "POST /go", {"json": NO_PLAN}, "409 not_ready", "no plan to run"),
    bad("go-without-plan-id", "POST /go", {"json": {}}, "422 invalid", "plan_id"),
    bad("go-extra", "POST /go", {"json": {**NO_PLAN, "speed": 2.0}}, "422 invalid", "speed"),
    bad("enable-not-an-object", "POST /enable", raw(b"true"), "422 invalid", "body"),
    bad("taps-missing-right", "POST /targets", {"json": {"left": TAP}}, "422 invalid", "right"),
    bad("taps-three-numbers", "POST /targets",
        {"json": {"left": {**TAP, "t": [1, 2, 3]}, "right": TAP}}, "422 invalid", "left.t"),
    bad("taps-nan", "POST /targets",
        raw(b'{"left": {"t": [NaN, 2], "x": [3, 4], "y": [5, 6]},'
            b' "right": {"t": [1, 2], "x": [3, 4], "y": [5, 6]}}'), "422 invalid", "left.t.0"),
    bad("taps-unknown-field", "POST /targets",
        {"json": {"left": {**TAP, "z": [7, 8]}, "right": TAP}}, "422 invalid", "left.z"),
    bad("epipolar-camera", "POST /vision/epipolar",
        {"json": {"camera": "middle", "pixel": [1.0, 2.0]}}, "422 invalid", "camera"),
    bad("epipolar-nan", "POST /vision/epipolar", raw(b'{"camera": "left", "pixel": [NaN, 2]}'),
        "422 invalid", "pixel"),
    bad("snap-radius-zero", "POST /vision/snap",
        {"json": {"camera": "left", "pixel": [1.0, 2.0], "radius_px": 0}}, "422 invalid",
        "radius_px"),
    bad("snap-radius-huge", "POST /vision/snap",
        {"json": {"camera": "left", "pixel": [1.0, 2.0], "radius_px": 500.0}}, "422 invalid",
        "radius_px"),
    bad("snap-kind", "POST /vision/snap",
        {"json": {"camera": "left", "pixel": [1.0, 2.0], "kind": "blob"}}, "422 invalid", "kind"),
    bad("release-to-a-number", "POST /control/release", {"json": {"to": 5}}, "422 invalid",
        "to"),
    bad("audit-limit-zero", "GET /audit", {"params": {"limit": 0}}, "422 invalid", "limit"),
    bad("audit-limit-huge", "GET /audit", {"params": {"limit": 10**6}}, "422 invalid", "limit"),
    bad("no-such-path", "GET /nothing-here", {}, "404 not_found", "Not Found"),
    bad("no-such-method", "PATCH /state", {}, "405 method_not_allowed", "Method Not Allowed"),
]
# fmt: on


def degenerate(change: Callable[[dict], None]) -> Callable[[Rig], dict]:
    def make(rig: Rig) -> dict:
        taps = taps_of(rig)
        change(taps)
        return taps

    return make


def _both_left(taps: dict) -> None:
    taps["right"] = dict(taps["left"])


def _x_on_t(taps: dict) -> None:
    taps["left"]["x"] = taps["left"]["t"]


def _y_on_t(taps: dict) -> None:
    taps["right"]["y"] = taps["right"]["t"]


def _outside(taps: dict) -> None:
    taps["left"]["t"] = (-50.0, 240.0)


def _t_swapped(taps: dict) -> None:
    taps["left"]["t"], taps["right"]["t"] = taps["right"]["t"], taps["left"]["t"]


class TestRefusals:
    @pytest.mark.parametrize("token", [None, UNKNOWN_TOKEN], ids=["no-token", "unknown-token"])
    @pytest.mark.parametrize(("method", "path", "body"), ENDPOINTS, ids=ids(ENDPOINTS))
    def test_every_endpoint_needs_a_known_token(
        self, ready: Api, method: str, path: str, body: dict | None, token: str | None
    ) -> None:
        target = ready.ok("GET", "/targets/current", "viewer")
        with ready.rig.watch() as watch:
            response = ready.request(method, path, token, json=body)
        assert_problem(response, 401, "unauthorized")
        assert response.headers["www-authenticate"] == "Bearer"
        assert UNKNOWN_TOKEN not in response.text
        watch.assert_still()
        assert_unchanged(ready, target)

    @pytest.mark.parametrize(
        ("method", "path", "body"),
        [
            *MOTION_COMMANDS,
            ("POST", "/targets", None),
            ("DELETE", "/targets/current", None),
            ("POST", "/control/acquire", {}),
            ("POST", "/control/request", {}),
            ("GET", "/audit", None),
        ],
        ids=ids(
            [
                *MOTION_COMMANDS,
                ("POST", "/targets"),
                ("DELETE", "/targets/current"),
                ("POST", "/control/acquire"),
                ("POST", "/control/request"),
                ("GET", "/audit"),
            ]
        ),
    )
    def test_a_viewer_may_not_command(
        self, ready: Api, method: str, path: str, body: dict | None
    ) -> None:
        target = ready.ok("GET", "/targets/current", "viewer")
        if path == "/targets":
            body = taps_of(ready.rig)
        with ready.rig.watch() as watch:
            response = ready.request(method, path, "viewer", json=body)
            time.sleep(SETTLE_S)
        detail = assert_problem(response, 403, "forbidden")["detail"]
        assert "'viewer'" in detail and "stop" in detail  # the role, and what it may do
        watch.assert_still()
        assert_unchanged(ready, target)

    def test_an_operator_may_not_read_the_audit(self, ready: Api) -> None:
        assert_problem(ready.get("/audit", "op"), 403, "forbidden")

    @pytest.mark.parametrize(
        ("method", "path", "body"),
        [*MOTION_COMMANDS, ("POST", "/control/release", {}), ("POST", "/control/deny", {})],
        ids=ids([*MOTION_COMMANDS, ("POST", "/control/release"), ("POST", "/control/deny")]),
    )
    def test_an_operator_without_the_lock_is_not_in_control(
        self, ready: Api, method: str, path: str, body: dict
    ) -> None:
        target = ready.ok("GET", "/targets/current", "viewer")
        with ready.rig.watch() as watch:
            response = ready.request(method, path, "op2", json=body)
            time.sleep(SETTLE_S)
        detail = assert_problem(response, 409, "not_in_control")["detail"]
        assert "'op'" in detail and "'op2'" in detail  # the holder, and who asked
        watch.assert_still()
        assert_unchanged(ready, target)

    def test_a_second_operator_cannot_take_control(self, ready: Api) -> None:
        detail = assert_problem(ready.post("/control/acquire", "op2"), 409, "not_in_control")
        assert "'op'" in detail["detail"]
        assert ready.ok("GET", "/control", "viewer")["holder"] == "op"

    @pytest.mark.parametrize(
        ("method", "path", "kwargs", "status", "error", "says"),
        BAD_INPUT,
    )
    def test_bad_input_is_refused_with_a_reason_and_nothing_moves(
        self,
        ready: Api,
        method: str,
        path: str,
        kwargs: dict[str, Any],
        status: int,
        error: str,
        says: str,
    ) -> None:
        target = ready.ok("GET", "/targets/current", "viewer")
        who = "system" if path == "/audit" else "op"
        headers = JSON if "content" in kwargs else {}
        with ready.rig.watch() as watch:
            response = ready.request(method, path, who, headers=headers, **kwargs)
            time.sleep(SETTLE_S)
        body = assert_problem(response, status, error)
        assert says in body["detail"], body["detail"]
        watch.assert_still()
        assert_unchanged(ready, target)

    @pytest.mark.parametrize(
        "make_taps",
        [degenerate(f) for f in (_both_left, _x_on_t, _y_on_t, _outside, _t_swapped)],
        ids=["left-taps-twice", "x-on-t", "y-on-t", "outside-the-image", "t-swapped"],
    )
    def test_degenerate_taps_are_refused_and_change_nothing(
        self, ready: Api, make_taps: Callable[[Rig], dict]
    ) -> None:
        target = ready.ok("GET", "/targets/current", "viewer")
        response = ready.post("/targets", json=make_taps(ready.rig))
        assert_problem(response, 422, "degenerate_taps")
        assert_unchanged(ready, target)

    def test_a_body_that_is_not_utf8_is_a_422(self, ready: Api) -> None:
        body = b'{"velocities_rad_s": "\xff"}'
        assert_problem(ready.post("/teleop", "op", content=body, headers=JSON), 422, "invalid")

    def test_no_token_and_a_malformed_body_is_still_401_and_audited(self, ready: Api) -> None:
        response = ready.post("/teleop", who=None, content=b"{", headers=JSON)
        assert_problem(response, 401, "unauthorized")
        assert any(e["principal"] is None for e in ready.audit(limit=10))


# -- the control lock -------------------------------------------------------------------------


def test_acquire_and_a_second_operator_is_refused_naming_the_holder(api: Api) -> None:
    control = api.ok("POST", "/control/acquire", "op")
    assert control["holder"] == "op" and control["holder_role"] == "operator"
    assert api.ok("POST", "/control/acquire", "op")["holder"] == "op"  # again: still yours
    detail = assert_problem(api.post("/control/acquire", "op2"), 409, "not_in_control")["detail"]
    assert "'op'" in detail
    assert api.ok("GET", "/control", "viewer")["holder"] == "op"
    assert api.state()["control"]["holder"] == "op"


def test_request_then_hand_over_to_the_requester(api: Api) -> None:
    api.ready("op", "teleop")
    pending = api.ok("POST", "/control/request", "op2")
    assert pending["holder"] == "op"
    assert pending["handover_request"]["from"] == "op2"
    assert api.ok("GET", "/control", "viewer")["handover_request"]["from"] == "op2"
    control = api.ok("POST", "/control/release", "op", json={"to": "op2"})
    assert control["holder"] == "op2" and control["handover_request"] is None
    assert_problem(api.teleop(ZERO, "op"), 409, "not_in_control")
    assert api.teleop(ZERO, "op2").status_code == 200


def test_hand_over_to_someone_who_did_not_ask_changes_nothing(api: Api) -> None:
    api.take_control("op")
    api.ok("POST", "/control/request", "op2")
    response = api.post("/control/release", "op", json={"to": "system"})
    assert response.status_code == 422 and "op2" in response.json()["detail"]
    control = api.ok("GET", "/control", "viewer")
    assert control["holder"] == "op" and control["handover_request"]["from"] == "op2"


def test_deny_a_request(api: Api) -> None:
    api.take_control("op")
    api.ok("POST", "/control/request", "op2")
    assert_problem(api.post("/control/deny", "op2"), 409, "not_in_control")
    control = api.ok("POST", "/control/deny", "op")
    assert control["holder"] == "op" and control["handover_request"] is None
    assert api.ok("GET", "/control", "viewer")["holder"] == "op"


def test_release_frees_the_lock(api: Api) -> None:
    api.take_control("op")
    assert api.ok("POST", "/control/release", "op")["holder"] is None
    assert api.ok("POST", "/control/request", "op2")["holder"] == "op2"  # free: granted


def test_an_unanswered_request_is_granted_after_the_timeout(
    make_api: Callable[..., Api],
) -> None:
    api = make_api(handover_timeout_s=1.0)
    api.take_control("op")
    assert api.ok("POST", "/control/request", "op2")["holder"] == "op"
    assert wait_for(lambda: api.ok("GET", "/control", "viewer")["holder"] == "op2", 10.0)
    assert api.ok("GET", "/control", "viewer")["handover_request"] is None
    assert_problem(api.teleop(ZERO, "op"), 409, "not_in_control")


@pytest.mark.parametrize("how", ["release-to-requester", "timeout"])
def test_control_changing_hands_stops_a_motion(make_api: Callable[..., Api], how: str) -> None:
    api = make_api(handover_timeout_s=1.0)
    motion = start_assisted_motion(api)
    api.ok("POST", "/control/request", "op2")
    if how == "release-to-requester":
        api.ok("POST", "/control/release", "op", json={"to": "op2"})
    assert wait_for(lambda: api.ok("GET", "/control", "viewer")["holder"] == "op2", 10.0)
    assert_stopped_for_good(api)
    assert_ended_by(api, motion, "control passed from op")


# -- stop, e-stop, mode switches during a motion ---------------------------------------------


@pytest.mark.parametrize(
    ("who", "method", "path", "body", "reason"),
    [
        ("viewer", "POST", "/stop", {}, "stop by viewer"),
        ("viewer", "POST", "/estop", {}, "e-stop"),
        ("op", "PUT", "/mode", {"mode": "teleop"}, "mode teleop"),
        ("op", "PUT", "/tool-possession", {"holding_tool": True}, "holding the tool"),
    ],
    ids=["viewer-stop", "viewer-estop", "mode-switch", "tool-possession"],
)
def test_interrupting_a_motion_stops_the_arm_for_good(
    api: Api, who: str, method: str, path: str, body: dict | None, reason: str
) -> None:
    motion = start_assisted_motion(api)
    response = api.request(method, path, who, json=body)
    assert response.status_code == 200, response.text
    assert response.json()["ok"] is True
    if path == "/estop":
        assert wait_for(lambda: api.rig.controller_state() == ControllerState.ESTOP, 3.0)
        # The backend reports it from the next status frame it reads: wait for that too.
        assert wait_for(lambda: api.state()["controller"]["state"] == "ESTOP", 3.0)
    assert_stopped_for_good(api)
    assert_ended_by(api, motion, reason)
    assert_problem(api.post("/go", "op", json=NO_PLAN), 409, "not_ready")  # the plan is gone


def test_a_viewers_estop_reaches_the_controller_and_enable_is_the_way_back(api: Api) -> None:
    """Routing and roles: that the e-stop latches and refuses motion until Enable is the
    loop's (tests/backend/control/test_loop.py); here, that REST gets it there."""
    api.ready("op", "teleop")
    assert api.ok("POST", "/estop", "viewer", json={})["ok"] is True
    assert wait_for(lambda: api.rig.controller_state() == ControllerState.ESTOP, 3.0)
    assert wait_for(lambda: api.state()["controller"]["state"] == "ESTOP", 3.0)
    refused = assert_problem(api.teleop([TELEOP_SPEED_RAD_S, 0, 0, 0, 0, 0]), 409, "not_ready")
    assert "enable" in refused["detail"].lower() and "Enable" in api.state()["hint"]
    api.enable("op")
    assert api.state()["controller"]["state"] == "ENABLED"
    entries = [e for e in api.audit() if e["command"] in ("estop", "enable")]
    assert [(e["command"], e["principal"], e["result"]) for e in entries[-2:]] == [
        ("estop", "viewer", "ok"),
        ("enable", "op", "ok"),
    ]


def test_stop_and_estop_are_accepted_from_everyone_in_control_or_not(api: Api) -> None:
    api.take_control("op")
    for who in TOKENS:
        assert api.ok("POST", "/stop", who, json={})["ok"] is True
    for who in TOKENS:
        assert api.ok("POST", "/estop", who)["ok"] is True
    assert wait_for(lambda: api.rig.controller_state() == ControllerState.ESTOP, 3.0)


# -- tele-operation ----------------------------------------------------------------------------


def test_teleop_over_rest_reaches_the_arm_and_is_audited(api: Api) -> None:
    """Routing: the velocities reach the arm's joint 1 the commanded way. That only that
    joint moves and that the deadman stops it is the loop's (test_loop.py)."""
    api.ready("op", "teleop")
    q0 = api.rig.q()
    with api.rig.watch() as watch:
        codes = teleop_for(api, 1.5)
        assert set(codes) == {200}
    assert watch.max_speed > MOVING_SPEED_RAD_S
    assert api.rig.q()[0] - q0[0] > MOVED_RAD, "joint 1 did not move the commanded way"
    teleops = [e for e in api.audit() if e["command"] == "teleop"][-len(codes) :]
    assert len(teleops) == len(codes)
    assert {(e["principal"], e["role"], e["result"]) for e in teleops} == {("op", "operator", "ok")}


def test_teleop_in_assist_mode_is_the_wrong_mode(api: Api) -> None:
    api.ready("op", "assist")
    with api.rig.watch() as watch:
        response = api.teleop([TELEOP_SPEED_RAD_S, 0, 0, 0, 0, 0])
        time.sleep(0.3)
    assert_problem(response, 409, "wrong_mode")
    watch.assert_still()


def test_teleop_of_a_disabled_controller_is_refused(api: Api) -> None:
    api.take_control("op")
    api.ok("POST", "/estop", "viewer")  # whatever the previous test left: not enabled
    assert wait_for(lambda: api.rig.controller_state() == ControllerState.ESTOP, 3.0)
    with api.rig.watch() as watch:
        response = api.teleop([TELEOP_SPEED_RAD_S, 0, 0, 0, 0, 0])
        time.sleep(0.3)
    assert_problem(response, 409, "not_ready")
    watch.assert_still()


# -- estimation, epipolar guidance, overlays ---------------------------------------------------


def test_ideal_taps_estimate_the_known_pose(api: Api) -> None:
    api.take_control("op")  # the target is the holder's to set
    target = api.ok("POST", "/targets", json=taps_of(api.rig))
    error_m = np.linalg.norm(np.array(target["position_m"]) - DEFAULT_OBJECT[:3, 3])
    assert error_m < POSITION_TOLERANCE_M
    truth = DEFAULT_OBJECT[:3, :3]
    assert rotation_error_deg(target["quaternion_xyzw"], truth) < ROTATION_TOLERANCE_DEG
    as_matrix = Rotation.from_matrix(np.array(target["rotation"])).as_quat()
    assert rotation_error_deg(as_matrix.tolist(), truth) < ROTATION_TOLERANCE_DEG
    assert target["ray_gap_mm"] < 1.0
    assert target["holding_tool"] is False
    assert target["offset_mm"] == pytest.approx(OFFSET_M * 1000)
    goal_error = np.linalg.norm(np.array(target["goal"]["position_m"]) - eq6_goal(DEFAULT_OBJECT))
    assert goal_error < POSITION_TOLERANCE_M
    assert rotation_error_deg(target["goal"]["quaternion_xyzw"], truth) < ROTATION_TOLERANCE_DEG
    assert api.ok("GET", "/targets/current", "viewer") == target
    assert api.state()["has_target"] is True


def test_overlays_are_the_projections_of_the_object_and_goal_frames(api: Api) -> None:
    taps = taps_of(api.rig)
    api.take_control("op")
    overlay = api.ok("POST", "/targets", json=taps)["overlay"]
    origin, axes = DEFAULT_OBJECT[:3, 3], DEFAULT_OBJECT[:3, :3]
    for side in ("left", "right"):
        drawn = overlay[side]["object"]
        assert np.linalg.norm(np.array(drawn["origin"]) - taps[side]["t"]) < PIXEL_TOLERANCE_PX
        calibration = getattr(api.rig.cameras, side)
        tips = project(calibration, origin + 0.1 * axes.T)  # each axis 0.1 m from the origin
        for name, tip in zip("xyz", tips, strict=True):
            assert np.linalg.norm(np.array(drawn[name]) - tip) < PIXEL_TOLERANCE_PX, (side, name)
        goal = project(calibration, eq6_goal(DEFAULT_OBJECT)[None, :])[0]
        goal_drawn = np.array(overlay[side]["goal"]["origin"])
        assert np.linalg.norm(goal_drawn - goal) < PIXEL_TOLERANCE_PX


def inside(polygon: np.ndarray, points: np.ndarray, slack_px: float) -> np.ndarray:
    """Whether each point lies in the closed polygon or within ``slack_px`` of it (OpenCV)."""
    contour = polygon.astype(np.float32).reshape(-1, 1, 2)
    return np.array(
        [cv2.pointPolygonTest(contour, (float(u), float(v)), True) >= -slack_px for u, v in points]
    )


def test_the_target_carries_its_95_percent_bounds_drawn_as_opencv_projects_them(api: Api) -> None:
    """The ellipse holds the image of the reported ellipsoid (semi-axes and directions,
    sampled on its surface, projected by OpenCV) and touches its edge; each cone holds the
    image of the cone of its reported bound around the true axis."""
    api.take_control("op")
    target = api.ok("POST", "/targets", json=taps_of(api.rig))
    u = target["uncertainty"]
    assert u["tap_sigma_px"] == pytest.approx(1.5)
    semi = np.array(u["position_95_mm"]) / 1000
    directions = np.array(u["position_95_axes"])
    assert np.all(np.diff(semi) <= 0) and np.allclose(
        directions @ directions.T, np.eye(3), atol=1e-5
    )
    assert all(0.0 < b < 25.0 for b in u["rotation_95_deg"])
    rng = np.random.default_rng(1)
    sphere = rng.normal(size=(2000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    surface = DEFAULT_OBJECT[:3, 3] + (sphere * semi) @ directions
    for side in ("left", "right"):
        calibration = getattr(api.rig.cameras, side)
        ellipse = np.array(target["overlay"][side]["ellipse"])
        pixels = project(calibration, surface)
        assert inside(ellipse, pixels, 0.05).all(), side
        reach = np.linalg.norm(pixels - pixels.mean(axis=0), axis=1).max()
        edge = np.linalg.norm(ellipse - pixels.mean(axis=0), axis=1).max()
        assert edge == pytest.approx(reach, rel=0.02), side  # not larger than the ellipsoid
        for i, axis in enumerate("xyz"):
            bound = np.radians(u["rotation_95_deg"][i])
            n = DEFAULT_OBJECT[:3, i]
            across = np.cross(n, [0.0, 0.0, 1.0])
            across /= np.linalg.norm(across)
            around = np.cross(n, across)
            phi = np.linspace(0, 2 * np.pi, 90)[:, None]
            rim = DEFAULT_OBJECT[:3, 3] + 0.1 * (
                np.cos(bound) * n + np.sin(bound) * (np.cos(phi) * across + np.sin(phi) * around)
            )
            cone = np.array(target["overlay"][side]["cones"][axis])
            assert inside(cone, project(calibration, rim), 0.1).all(), (side, axis)


def test_an_x_flipped_in_one_view_is_refused_naming_the_taps_to_redo(api: Api) -> None:
    taps = taps_of(api.rig)
    t, x = np.array(taps["left"]["t"]), np.array(taps["left"]["x"])
    taps["left"]["x"] = tuple(2 * t - x)  # on the other side of T
    api.take_control("op")
    body = assert_problem(api.post("/targets", json=taps), 422, "degenerate_taps")
    assert "disagree on the direction of the approach axis" in body["detail"]
    assert sorted((r["camera"], r["tap"]) for r in body["redo"]) == [("left", "x"), ("right", "x")]


@pytest.mark.parametrize(("source", "other"), [("left", "right"), ("right", "left")])
def test_the_epipolar_curve_passes_through_the_true_point(
    api: Api, source: str, other: str
) -> None:
    taps = taps_of(api.rig)
    answer = api.ok(
        "POST", "/vision/epipolar", "viewer", json={"camera": source, "pixel": taps[source]["t"]}
    )
    assert answer["camera"] == other
    curve = np.array(answer["points"])
    assert len(curve) >= 10
    calibration = getattr(api.rig.cameras, other)
    assert np.all((curve >= -0.5) & (curve <= [calibration.width - 0.5, calibration.height - 0.5]))
    # Independently: OpenCV's projection of the true point into the other view.
    true_pixel = project(calibration, DEFAULT_OBJECT[:3, 3][None, :])[0]
    assert distance_to_polyline(true_pixel, curve) < EPIPOLAR_TOLERANCE_PX
    for point in (DEFAULT_OBJECT[:3, 3] + 0.2 * DEFAULT_OBJECT[:3, 0],):  # X lies on X's curve
        answer = api.ok(
            "POST",
            "/vision/epipolar",
            "viewer",
            json={
                "camera": source,
                "pixel": project(getattr(api.rig.cameras, source), point)[0].tolist(),
            },
        )
        pixel = project(calibration, point[None, :])[0]
        assert distance_to_polyline(pixel, np.array(answer["points"])) < EPIPOLAR_TOLERANCE_PX


class StillStream:
    """A camera stream holding one frame (the backend reads ``latest()``, the hub
    ``listeners``, the status figures ``status`` and ``kind``)."""

    kind = "mjpeg"

    def __init__(self, camera: str, jpeg: bytes) -> None:
        self.frame = StreamFrame(camera, jpeg, 7, time.time(), time.time())
        self.status = "live"
        self.listeners: list = []

    def latest(self) -> StreamFrame:
        return self.frame


def test_a_tap_snaps_onto_the_newest_frame(api: Api, monkeypatch) -> None:
    """The default scene rendered (`tests/backend/vision/rendered`) as the left camera's
    newest frame; the oracle is the handle's silhouette line projected by OpenCV."""
    snap_request = {"camera": "left", "pixel": [320.0, 240.0]}
    assert_problem(api.post("/vision/snap", "viewer", json=snap_request), 409, "not_ready")
    image = rendered.frames("numpy")["left"]
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, rendered.JPEG_QUALITY])
    assert ok
    monkeypatch.setitem(api.rig.backend.streams, "left", StillStream("left", jpeg.tobytes()))
    axis, line, _ = rendered.handle_lines("left")
    towards = (axis[14] - line[14]) / np.linalg.norm(axis[14] - line[14])
    tap = line[14] + 2.0 * towards
    answer = api.ok(
        "POST", "/vision/snap", "viewer", json={"camera": "left", "pixel": tap.tolist()}
    )
    assert answer["kind"] == "edge" and answer["sequence"] == 7 and len(answer["line"]) == 2
    assert rendered.distance_to_polyline(answer["snapped"], line) < SNAP_TOLERANCE_PX
    assert answer["distance_px"] == pytest.approx(2.0, abs=SNAP_TOLERANCE_PX)
    water = api.ok("POST", "/vision/snap", "viewer", json={"camera": "left", "pixel": [40.0, 40.0]})
    assert water == {
        "camera": "left",
        "sequence": 7,
        "snapped": None,
        "line": None,
        "kind": None,
        "strength": None,
        "distance_px": None,
    }
    # on the handle's axis, its silhouette lines 3.2 px away: nothing within 2 px
    narrow = {"camera": "left", "pixel": axis[14].tolist(), "radius_px": 2.0}
    assert api.ok("POST", "/vision/snap", "viewer", json=narrow)["snapped"] is None


def test_tool_possession_changes_the_offset_of_the_current_target(api: Api) -> None:
    api.ready("op", "assist")
    api.ok("POST", "/targets", json=taps_of(api.rig))
    api.ok("PUT", "/tool-possession", json={"holding_tool": True})
    assert api.state()["holding_tool"] is True
    target = api.ok("GET", "/targets/current", "viewer")
    assert target["holding_tool"] is True
    assert target["offset_mm"] == pytest.approx((OFFSET_M + TOOL_LENGTH_M) * 1000)
    goal = np.array(target["goal"]["position_m"])
    expected = eq6_goal(DEFAULT_OBJECT, OFFSET_M + TOOL_LENGTH_M)
    assert np.linalg.norm(goal - expected) < POSITION_TOLERANCE_M


def test_forget_the_target(api: Api) -> None:
    api.ready("op", "assist")
    api.ok("POST", "/targets", json=taps_of(api.rig))
    assert api.ok("DELETE", "/targets/current")["ok"] is True
    assert api.state()["has_target"] is False
    assert api.get("/targets/current", "viewer").status_code in (404, 409)
    assert_problem(api.post("/plan", json={}), 409, "not_ready")


def test_no_current_target_is_404(api: Api) -> None:
    assert_problem(api.get("/targets/current", "viewer"), 404, "not_found")


def test_an_unreachable_target_is_refused_and_nothing_moves(api: Api) -> None:
    api.ready("op", "assist")
    target = api.ok("POST", "/targets", json=taps_of(api.rig, FAR_OBJECT))
    assert np.linalg.norm(np.array(target["position_m"]) - FAR_OBJECT[:3, 3]) < 0.01
    with api.rig.watch() as watch:
        response = api.post("/plan", json={})
        assert_problem(response, 422, "unreachable")
        assert_problem(api.post("/go", json=NO_PLAN), 409, "not_ready")
        time.sleep(0.3)
    watch.assert_still()
    assert api.state()["pending_plan"] is False


# -- planning and assisted motion --------------------------------------------------------------


def test_plan_previews_a_path_from_the_tcp_to_the_goal(api: Api) -> None:
    api.ready("op", "assist")
    target = api.ok("POST", "/targets", json=taps_of(api.rig))
    tcp = truth_tcp(api.rig)[:3, 3]
    with api.rig.watch() as watch:
        preview = api.ok("POST", "/plan", json={})
    watch.assert_still()  # a plan is only a plan
    samples = preview["samples"]
    times = [s["t_s"] for s in samples]
    assert times[0] == 0.0 and times[-1] == pytest.approx(preview["duration_s"], abs=1e-3)
    assert all(b > a for a, b in itertools.pairwise(times))
    assert np.linalg.norm(np.array(samples[0]["position_m"]) - tcp) < TCP_TOLERANCE_M
    end = np.array(samples[-1]["position_m"])
    assert np.linalg.norm(end - np.array(target["goal"]["position_m"])) < 1e-5
    assert np.linalg.norm(end - eq6_goal(DEFAULT_OBJECT)) < POSITION_TOLERANCE_M
    assert preview["goal"] == target["goal"]
    assert preview["min_sigma"] >= api.rig.backend.config.planner.min_sigma
    assert preview["max_check_error_mm"] <= api.rig.backend.config.planner.max_check_error_mm
    points = np.array([s["position_m"] for s in samples])
    for side in ("left", "right"):
        drawn = preview["path"][side]
        assert len(drawn) == len(samples)
        expected = project(getattr(api.rig.cameras, side), points)
        assert np.max(np.linalg.norm(np.array(drawn) - expected, axis=1)) < PIXEL_TOLERANCE_PX
    assert api.state()["pending_plan"] is True


def test_go_moves_the_arm_to_the_goal(make_rig: Callable[..., Rig], make_api: Callable) -> None:
    """On a rig of its own: afterwards the arm is at the goal, which no other test wants.

    A motion that a starved machine faults (see `starved`: the in-process rig shares one
    interpreter) is planned and started again from where it stopped, up to
    MOTION_ATTEMPTS times; any other fault, or missing the goal, fails at once."""
    api = make_api(on=make_rig())
    q0 = api.rig.q()
    for _ in range(MOTION_ATTEMPTS):
        motion = start_assisted_motion(api, min_duration_s=0.0)
        moving = api.state()
        assert moving["activity"] == "assist" or starved(moving["fault"]), moving["fault"]
        timeout = motion.preview["duration_s"] + 20.0
        assert wait_for(lambda: api.rig.backend.activity == Activity.HOLD, timeout, 0.1)
        done = api.state()
        if not starved(done["fault"]):
            break
    else:
        pytest.skip(f"the loaded machine starved the in-process rig: {done['fault']}")
    assert done["fault"] is None
    assert done["last_result"]["reached"] is True
    assert done["last_result"]["position_error_mm"] <= 2.0
    assert np.max(np.abs(api.rig.q() - q0)) > MOVED_RAD
    tcp = truth_tcp(api.rig)
    assert np.linalg.norm(tcp[:3, 3] - eq6_goal(DEFAULT_OBJECT)) < GOAL_TOLERANCE_M
    goal = np.array(motion.preview["goal"]["position_m"])
    assert np.linalg.norm(tcp[:3, 3] - goal) < GOAL_TOLERANCE_M


@pytest.mark.parametrize(
    ("path", "body"),
    [
        ("/teleop", {"velocities_rad_s": ["0.1", 0, 0, 0, 0, 0]}),
        ("/teleop", {"velocities_rad_s": [0, 0, 0, 0, 0, True]}),
        ("/tool-possession", {"holding_tool": "yes"}),
        ("/tool-possession", {"holding_tool": 1}),
    ],
    ids=["string-velocity", "bool-velocity", "string-bool", "int-bool"],
)
def test_wrong_json_types_are_refused(api: Api, path: str, body: dict) -> None:
    api.ready("op", "teleop")
    method = "PUT" if path == "/tool-possession" else "POST"
    with api.rig.watch() as watch:
        response = api.request(method, path, "op", json=body)
        api.ok("POST", "/stop", "viewer", json={})
    assert_problem(response, 422, "invalid")
    assert api.state()["holding_tool"] is False
    watch.assert_still()


# -- the audit ---------------------------------------------------------------------------------


def test_every_command_is_audited_with_who_what_and_the_result(api: Api) -> None:
    teleop = {"velocities_rad_s": ZERO}
    steps: list[tuple[str | None, str, str, dict | None, str, str]] = [
        # (who, method, path, body, audited command, result)
        ("viewer", "POST", "/teleop", teleop, "teleop", "refused"),
        ("op", "POST", "/teleop", teleop, "teleop", "refused"),
        ("op", "POST", "/control/acquire", {}, "control.acquire", "ok"),
        ("op2", "POST", "/control/acquire", {}, "control.acquire", "refused"),
        ("op", "POST", "/enable", {}, "enable", "ok"),
        ("op", "PUT", "/mode", {"mode": "teleop"}, "mode", "ok"),
        ("op", "POST", "/plan", {}, "plan", "refused"),
        ("op", "POST", "/teleop", teleop, "teleop", "ok"),
        ("op", "PUT", "/tool-possession", {"holding_tool": False}, "tool_possession", "ok"),
        ("op", "POST", "/targets", taps_of(api.rig), "estimate", "ok"),
        ("op", "DELETE", "/targets/current", None, "clear_target", "ok"),
        ("op", "POST", "/go", NO_PLAN, "go", "refused"),
        ("viewer", "POST", "/stop", {}, "stop", "ok"),
        ("viewer", "POST", "/estop", {}, "estop", "ok"),
        ("op2", "POST", "/control/request", {}, "control.request", "ok"),
        ("op", "POST", "/control/deny", {}, "control.deny", "ok"),
        ("op2", "POST", "/control/request", {}, "control.request", "ok"),
        ("op", "POST", "/control/release", {"to": "op2"}, "control.release", "ok"),
        ("op", "POST", "/control/release", {}, "control.release", "refused"),
        (None, "POST", "/stop", {}, "POST /api/v1/stop", "refused"),
    ]
    for who, method, path, body, _, result in steps:
        response = api.request(method, path, who, json=body)
        assert (response.status_code == 200) == (result == "ok"), (path, response.text)
    entries = list(reversed(api.audit()))  # oldest first
    got = [(e["principal"], e["role"], e["channel"], e["command"], e["result"]) for e in entries]
    expected = [
        (who, TOKENS[who][0] if who else None, "rest", command, result)
        for who, _, _, _, command, result in steps
    ]
    assert got == expected
    by_command = {e["command"]: e for e in entries}
    assert by_command["mode"]["params"] == {"mode": "teleop"}
    assert by_command["control.release"]["params"] == {"to": None}  # the last one
    assert by_command["estimate"]["params"]["left"]["t"] == pytest.approx(
        list(steps[9][3]["left"]["t"])
    )
    refused = [e for e in entries if e["result"] == "refused"]
    assert all(isinstance(e["detail"], str) and e["detail"] for e in refused)
    assert all(e["time"].endswith("Z") for e in entries)
    assert_problem(api.get("/audit", "viewer"), 403, "forbidden")


# -- a dead bus ----------------------------------------------------------------------------------


def test_without_feedback_motion_commands_are_a_bus_fault(
    make_rig: Callable[..., Rig], make_api: Callable[..., Api]
) -> None:
    rig = make_rig()
    api = make_api(on=rig)
    api.ready("op", "teleop")
    rig.stop_emulator()
    state = api.wait_state(lambda s: s["link"]["status"] != "ok", 10.0)
    assert state["link"]["status"] in ("stale", "down")
    assert isinstance(state["hint"], str)
    health = api.get("/health", None)
    assert health.status_code == 503 and health.json()["status"] == "down"
    assert health.json()["link"] != "ok"
    for method, path, body in [
        ("POST", "/enable", {}),
        ("POST", "/teleop", {"velocities_rad_s": [TELEOP_SPEED_RAD_S, 0, 0, 0, 0, 0]}),
        ("POST", "/plan", {}),
        ("POST", "/go", NO_PLAN),
    ]:
        detail = assert_problem(api.request(method, path, "op", json=body), 503, "bus_fault")
        assert "CAN link" in detail["detail"]
    # Stopping is still accepted: it never needs the arm's answer.
    assert api.ok("POST", "/stop", "viewer", json={})["ok"] is True
    assert api.ok("POST", "/estop", "viewer", json={})["ok"] is True
    # Reading still works, and says what is wrong.
    assert api.ok("GET", "/state", "viewer")["link"]["status"] in ("stale", "down")
