"""TrialStore and validate_trial: every missing or wrong field is refused by name."""

from __future__ import annotations

import math
import sqlite3
from dataclasses import asdict, replace

import pytest

from backend.trials import Trial, TrialError, TrialRecorder, TrialStore, validate_trial
from backend.trials.recorder import RESTART_NOTE

from .conftest import T0

GOOD = {
    "operator": "ann",
    "set_index": 1,
    "mode": "conventional",
    "source": "page",
    "started_at": T0,
    "approaching_s": 30.0,
    "seizing_s": 15.0,
    "displacing_s": 80.0,
    "status": "complete",
    "ended_at": T0 + 125.0,
    "notes": "",
}


def refused(record: dict) -> TrialError:
    with pytest.raises(TrialError) as info:
        validate_trial(record)
    return info.value


def test_a_good_record_is_accepted_with_its_total():
    trial = validate_trial(GOOD)
    assert trial.total_s == pytest.approx(125.0)
    assert trial.step_end_at("approaching") == T0 + 30.0
    assert trial.step_end_at("displacing") == T0 + 125.0


@pytest.mark.parametrize(
    "field", ["operator", "set_index", "mode", "source", "started_at", "status"]
)
def test_each_missing_required_field_is_named(field):
    error = refused({k: v for k, v in GOOD.items() if k != field})
    assert error.field == field
    assert f"{field!r} is missing" in str(error)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("operator", ""),
        ("operator", "   "),
        ("operator", 7),
        ("operator", "x" * 65),
        ("operator", "tab\there"),
        ("set_index", 0),
        ("set_index", -2),
        ("set_index", 1.5),
        ("set_index", "1"),
        ("set_index", True),
        ("mode", "teleop"),
        ("mode", "Assisted"),
        ("source", "browser"),
        ("status", "done"),
        ("started_at", "yesterday"),
        ("started_at", math.nan),
        ("started_at", -1.0),
        ("approaching_s", -0.1),
        ("seizing_s", math.inf),
        ("displacing_s", "80"),
        ("displacing_s", 1e9),
        ("ended_at", False),
        ("notes", 5),
        ("notes", "n" * 2001),
        ("id", 0),
        ("id", "3"),
    ],
)
def test_each_wrong_field_is_named(field, value):
    error = refused(GOOD | {field: value})
    assert error.field == field
    assert f"field {field!r}" in str(error)


def test_an_unknown_field_is_named():
    error = refused(GOOD | {"jaw_s": 3.0})
    assert error.field == "jaw_s"
    assert "unknown field" in str(error)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"approaching_s": None}, "seizing_s"),  # a later step without the earlier one
        ({"displacing_s": None}, "displacing_s"),  # complete without every step
        ({"status": "running", "ended_at": None}, "status"),  # running, yet every step ended
        ({"status": "running", "displacing_s": None}, "ended_at"),  # running with an end
        ({"ended_at": T0 + 100.0}, "ended_at"),  # ended before the last step did
        ({"total_s": 120.0}, "total_s"),  # a total that is not the sum
    ],
)
def test_inconsistent_records_are_refused_by_field(changes, field):
    assert refused(GOOD | changes).field == field


def test_partial_and_aborted_records_are_fine():
    aborted = validate_trial(GOOD | {"status": "aborted", "seizing_s": None, "displacing_s": None})
    assert (aborted.status, aborted.seizing_s, aborted.displacing_s) == ("aborted", None, None)
    assert aborted.approaching_s == GOOD["approaching_s"]  # the finished step is kept
    running = validate_trial(GOOD | {"status": "running", "displacing_s": None, "ended_at": None})
    assert (running.status, running.displacing_s, running.ended_at) == ("running", None, None)


def test_insert_list_get_update(store):
    first = store.insert(GOOD)
    second = store.insert(GOOD | {"mode": "assisted", "started_at": T0 + 500.0, "ended_at": None})
    assert (first.id, second.id) == (1, 2)
    assert store.list() == [first, second]
    assert store.list(mode="assisted") == [second]
    assert store.list(operator="bob") == []
    assert store.get(1) == first and store.get(99) is None
    updated = store.update(replace(second, notes="rerun"))
    assert store.get(2).notes == "rerun" == updated.notes
    assert len(store) == 2


def test_update_validates_and_needs_a_stored_trial(store):
    trial = store.insert(GOOD)
    with pytest.raises(TrialError, match="'mode'"):
        store.update(replace(trial, mode="fast"))
    with pytest.raises(TrialError, match="'id'"):
        store.update(replace(trial, id=None))
    with pytest.raises(TrialError, match="not in"):
        store.update(replace(trial, id=42))


def test_insert_many_is_all_or_nothing_and_refuses_duplicates(store):
    store.insert(GOOD)
    with pytest.raises(TrialError, match=r"trial 2: .*already stored \(id 1\)"):
        store.insert_many([GOOD | {"set_index": 2}, GOOD])
    assert len(store) == 1
    with pytest.raises(TrialError, match="row 3: field 'mode'"):
        store.insert_many(
            [GOOD | {"set_index": 2}, GOOD | {"mode": "x"}], labels=["row 2", "row 3"]
        )
    assert len(store) == 1


def test_the_schema_itself_refuses_bad_rows(store, tmp_path):
    # A second line of defence for anyone writing the file with other tools.
    db = sqlite3.connect(store.path)
    with pytest.raises(sqlite3.IntegrityError):
        db.execute(
            "INSERT INTO trials (operator, set_index, mode, source, started_at, status) "
            "VALUES ('ann', 0, 'conventional', 'page', 1.0, 'complete')"
        )
    db.close()


def test_trials_survive_reopening_and_a_running_one_becomes_aborted(tmp_path):
    path = tmp_path / "t.sqlite3"
    store = TrialStore(path)
    kept = store.insert(GOOD)
    running = TrialRecorder(store).start("bob", 2, "assisted")
    store.close()
    store = TrialStore(path)
    TrialRecorder(store)  # a backend starting again
    assert store.get(kept.id) == kept
    after = store.get(running.id)
    assert after.status == "aborted" and RESTART_NOTE in after.notes
    store.close()


def test_opening_refuses_a_missing_directory_and_a_non_database(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing"):
        TrialStore(tmp_path / "nope" / "t.sqlite3")
    junk = tmp_path / "junk.sqlite3"
    junk.write_bytes(b"this is not a database" * 100)
    with pytest.raises(ValueError, match="not a usable SQLite file"):
        TrialStore(junk)


def test_a_trial_round_trips_through_its_dict():
    trial = validate_trial(GOOD)
    assert validate_trial(trial.as_dict()) == trial
    assert Trial(**asdict(trial)) == trial
