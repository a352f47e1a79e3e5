"""The test-harness endpoint: truth and fault control over loopback HTTP, JSON errors."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import pytest
from scipy.spatial import cKDTree

from emulator.harness import HarnessServer
from emulator.world.contact import CONTACT_TOLERANCE_M

from .test_contact_stops import (
    FINGER,
    ONTO_THE_ROV,
    SPACING_M,
    drawn_solids,
    drive,
    sampled_finger,
)
from .world.surfaces import Sampled

TOKEN = "harness-token-0123456789"
AUTHORIZED = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}


@pytest.fixture
def server(harness):
    server = HarnessServer(harness.node, TOKEN)
    server.start()
    yield server
    server.stop()


def call(server, method: str, path: str, body=None, headers=AUTHORIZED):
    data = (
        None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
    )
    request = urllib.request.Request(server.url + path, data=data, method=method, headers=headers)
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read())


def test_truth_reports_the_plants_joint_angles(harness, server):
    harness.run(0.3)
    status, truth = call(server, "GET", "/truth")
    assert status == 200
    assert truth["joints_rad"] == pytest.approx(harness.q.tolist())
    assert truth["controller_state"] == "DISABLED"


def test_faults_can_be_injected_listed_and_cleared(harness, server):
    assert call(server, "POST", "/faults", {"spec": "stuck=3"})[0] == 200
    status, faults = call(server, "GET", "/faults")
    assert status == 200 and faults == [
        {"kind": "stuck", "value": 3.0, "start_s": 0.0, "duration_s": None}
    ]
    harness.enable()
    harness.run(
        0.5, command=__import__("protocol.messages").messages.MotionCommand((0, 0, 0.2, 0, 0, 0))
    )
    assert harness.v[2] == 0.0  # the injected fault acts on the running emulator
    assert call(server, "DELETE", "/faults")[1] == {"cleared": "all"}
    assert call(server, "GET", "/faults")[1] == []


@pytest.mark.parametrize(
    ("method", "path", "body", "status", "text"),
    [
        ("POST", "/faults", {"spec": "bogus"}, 400, "bad fault spec"),
        ("POST", "/faults", {"nospec": 1}, 400, "expected"),
        ("POST", "/faults", b"{not json", 400, "malformed JSON"),
        ("POST", "/place", {"object": "tool"}, 400, "expected"),
        ("POST", "/place", {"object": "tool", "pose": [[1, 0], [0, 1]]}, 400, "4x4"),
        ("GET", "/nowhere", None, 404, "no route"),
    ],
)
def test_bad_requests_get_a_json_error_and_change_nothing(server, method, path, body, status, text):
    code, reply = call(server, method, path, body)
    assert code == status and text in reply["error"]
    assert call(server, "GET", "/faults")[1] == []


def test_truth_counts_the_contacts_and_a_reset_clears_them(make_harness):
    """The arm driven onto the ROV: /truth counts one contact and lists it, /events has
    its beginning; POST /reset clears the count."""
    harness = make_harness(initial_positions_deg=list(ONTO_THE_ROV.posture_deg))
    server = HarnessServer(harness.node, TOKEN)
    server.start()
    try:
        world = call(server, "GET", "/truth")[1]["world"]
        assert world["contacts_begun"] == 0 and world["contacts"] == []
        harness.enable()
        harness.run(2.5, command=drive(ONTO_THE_ROV))
        world = call(server, "GET", "/truth")[1]["world"]
        assert world["contacts_begun"] == 1
        assert [c["bodies"] for c in world["contacts"]] == [["jaw_right_finger", "rov_frame"]]
        events = call(server, "GET", "/events")[1]
        (began,) = [e for e in events if e["kind"] == "contact_began"]
        assert set(began["detail"]) == {"bodies", "distance_mm", "point_m", "blocks"}
        assert call(server, "POST", "/reset", {})[0] == 200
        assert call(server, "GET", "/truth")[1]["world"]["contacts_begun"] == 0
    finally:
        server.stop()


def sampled_distance_m(node, finger: str, solid: str) -> float:
    """The drawn finger's and the drawn solid's nearest surface samples, apart (m): an
    upper bound on their distance, within the two spacings of it."""
    drawn = drawn_solids(node)
    a, b = sampled_finger(drawn, finger), Sampled.of(drawn[solid], SPACING_M)
    return float(cKDTree(b.points).query(a.points)[0].min())


def test_clearance_gives_the_arms_nearest_pairs_by_their_distance(make_harness):
    """Folded back over the ROV, the lower finger's nearest solid is the ROV's frame, as
    far as their sampled surfaces say; driven onto it, it touches; a bad count is refused."""
    harness = make_harness(initial_positions_deg=list(ONTO_THE_ROV.posture_deg))
    server = HarnessServer(harness.node, TOKEN)
    server.start()
    try:
        harness.run(0.05)
        status, clearance = call(server, "GET", "/clearance?count=3")
        assert status == 200 and len(clearance["nearest"]) == 3
        distances = [n["distance_mm"] for n in clearance["nearest"]]
        assert distances == sorted(distances)
        frame = next(n for n in clearance["nearest"] if "rov_frame" in n["bodies"])
        assert frame["bodies"] == [FINGER, "rov_frame"]
        sampled_mm = 1000 * sampled_distance_m(harness.node, FINGER, ONTO_THE_ROV.solid)
        assert frame["distance_mm"] <= sampled_mm + 1e-3  # the samples lie on the surfaces
        assert sampled_mm <= frame["distance_mm"] + 2000 * SPACING_M
        assert frame["distance_mm"] > 20.0  # apart, before the drive
        harness.enable()
        harness.run(2.5, command=drive(ONTO_THE_ROV))
        nearest = call(server, "GET", "/clearance?count=1")[1]["nearest"]
        assert nearest[0]["bodies"] == [FINGER, "rov_frame"]
        assert nearest[0]["distance_mm"] <= 1000 * CONTACT_TOLERANCE_M
        for bad in ("0", "x", "1000"):
            code, reply = call(server, "GET", f"/clearance?count={bad}")
            assert code == 400 and "count" in reply["error"]
    finally:
        server.stop()
