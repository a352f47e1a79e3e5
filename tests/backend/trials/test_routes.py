"""The trial routes through the real app, and the station passing commands to the recorder."""

from __future__ import annotations

import csv
import io
import logging
import xml.etree.ElementTree as ET

import pytest

from backend.api.models import TeleopIn
from backend.errors import NotInControl
from backend.trials import table3

from .conftest import TOKENS, paper_like_trials

START = {"operator": "ann", "set_index": 1, "mode": "assisted"}


def problem(response, status: int, error: str) -> str:
    assert response.status_code == status, (response.status_code, response.text)
    body = response.json()
    assert body["error"] == error, body
    return body["detail"]


def last_audit(api, command: str) -> dict:
    return next(entry for entry in api.audit() if entry["command"] == command)


def switch(api, who: str = "op", **valves: str) -> None:
    """A teleop command accepted by the station (its link check skipped: no arm here)."""
    principal = api.station.tokens.lookup(TOKENS[who][1])
    params = TeleopIn(velocities_rad_s=[0.0] * 6, **valves).model_dump()
    api.station.execute(principal, "ws", "teleop", params, lambda: None)


@pytest.fixture
def in_control(api, monkeypatch):
    monkeypatch.setattr(api.station, "_require_link", lambda: None)
    api.ok("POST", "/control/acquire")
    return api


def test_start_answers_the_running_trial_and_audits_it(api):
    trial = api.ok("POST", "/trials/start", json=START | {"notes": "warm-up"})
    assert trial["status"] == "running" and trial["step"] == "approaching"
    assert trial["source"] == "page" and trial["notes"] == "warm-up"
    assert api.ok("GET", "/trials/current", "viewer") == trial
    entry = last_audit(api, "trials.start")
    assert entry["result"] == "ok" and entry["principal"] == "op" and entry["channel"] == "rest"
    assert entry["params"]["operator"] == "ann"


def test_a_runner_says_so(api):
    trial = api.ok("POST", "/trials/start", "system", json=START | {"source": "runner"})
    assert trial["source"] == "runner"


def test_viewers_may_read_but_not_start_or_abort(api):
    detail = problem(api.request("POST", "/trials/start", "viewer", json=START), 403, "forbidden")
    assert "starting a trial" in detail
    assert last_audit(api, "trials.start")["result"] == "refused"
    api.ok("POST", "/trials/start", json=START)
    problem(api.request("POST", "/trials/abort", "viewer", json={}), 403, "forbidden")
    assert api.ok("GET", "/trials", "viewer")[0]["operator"] == "ann"
    problem(api.request("GET", "/trials", None), 401, "unauthorized")


def test_a_second_start_is_refused_while_one_runs(api):
    first = api.ok("POST", "/trials/start", json=START)
    detail = problem(api.request("POST", "/trials/start", json=START), 409, "not_ready")
    assert f"trial {first['id']}" in detail
    assert last_audit(api, "trials.start")["result"] == "refused"


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (START | {"set_index": 0}, "set_index"),
        (START | {"set_index": "1"}, "set_index"),
        (START | {"mode": "teleop"}, "mode"),
        (START | {"source": "import"}, "source"),
        ({"set_index": 1, "mode": "assisted"}, "operator"),
        (START | {"speed": 3}, "speed"),
    ],
)
def test_a_bad_start_names_the_field(api, body, field):
    assert field in problem(api.request("POST", "/trials/start", json=body), 422, "invalid")
    assert api.ok("GET", "/trials/current") is None


def test_switch_events_through_the_station_time_the_steps(in_control):
    api = in_control
    api.ok("POST", "/trials/start", json=START)
    switch(api, jaw="close")  # before the jaw opened: not a boundary
    assert api.ok("GET", "/trials/current")["step"] == "approaching"
    switch(api, jaw="open")
    assert api.ok("GET", "/trials/current")["step"] == "seizing"
    with pytest.raises(NotInControl):  # refused: never a boundary
        switch(api, "system", jaw="close")
    assert api.ok("GET", "/trials/current")["step"] == "seizing"
    switch(api, jaw="close")
    switch(api, tool="close")
    assert api.ok("GET", "/trials/current") is None
    (done,) = api.ok("GET", "/trials", params={"status": "complete"})
    assert done["total_s"] == pytest.approx(
        done["approaching_s"] + done["seizing_s"] + done["displacing_s"]
    )


def test_a_failing_recorder_never_fails_the_command(in_control, monkeypatch, caplog):
    api = in_control

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(api.recorder, "on_command", broken)
    with caplog.at_level(logging.ERROR, logger="uw3hil.backend.api"):
        switch(api, jaw="open")
    assert "could not be recorded" in caplog.text


def test_abort(api):
    api.ok("POST", "/trials/start", json=START)
    trial = api.ok("POST", "/trials/abort", json={"reason": "cable slipped"})
    assert trial["status"] == "aborted" and trial["notes"] == "cable slipped"
    assert last_audit(api, "trials.abort")["params"] == {"reason": "cable slipped"}
    assert "no trial" in problem(api.request("POST", "/trials/abort"), 409, "not_ready")
    api.ok("POST", "/trials/start", json=START)
    assert api.ok("POST", "/trials/abort")["notes"] == "aborted by op"


def test_list_filters(api):
    api.recorder.store.insert_many(paper_like_trials(sets=2))
    assert len(api.ok("GET", "/trials")) == 8
    assert {t["mode"] for t in api.ok("GET", "/trials", params={"mode": "assisted"})} == {
        "assisted"
    }
    assert len(api.ok("GET", "/trials", params={"operator": "B"})) == 4
    assert "mode" in problem(api.request("GET", "/trials", params={"mode": "x"}), 422, "invalid")


def test_report_figures_and_export(api):
    trials = api.recorder.store.insert_many(paper_like_trials())
    report = api.ok("GET", "/trials/report", "viewer")
    assert report["n_pairs"] == 12 and report["note"] is None
    expected = table3(trials).to_dict()
    assert report["rows"] == expected["rows"]
    assert report["text"].splitlines()[0].startswith("Mean step times")
    svg = api.ok("GET", "/trials/boxplot.svg", "viewer")
    assert svg.headers["content-type"].startswith("image/svg+xml")
    assert ET.fromstring(svg.content).tag.endswith("svg")
    png = api.ok("GET", "/trials/boxplot.png", "viewer")
    assert png.headers["content-type"] == "image/png" and png.content[:4] == b"\x89PNG"
    exported = api.ok("GET", "/trials/export.csv", "viewer")
    assert exported.headers["content-type"].startswith("text/csv")
    assert "attachment" in exported.headers["content-disposition"]
    assert len(list(csv.reader(io.StringIO(exported.text)))) == len(trials) + 1


def test_a_station_without_trials_says_so(make_api):
    api = make_api(recording=False)
    assert "records no trials" in problem(api.request("GET", "/trials"), 409, "not_ready")
    problem(api.request("POST", "/trials/start", json=START), 409, "not_ready")
