"""CSV export and import: an exact round trip, and refusals that name the row and field."""

from __future__ import annotations

import csv
import io
from dataclasses import replace

import pytest

from backend.trials import Trial, TrialError
from backend.trials.csvio import COLUMNS, export_csv, import_csv, parse_csv

from .conftest import T0, paper_like_trials

HEADER = "operator,set_index,mode,started_at,approaching_s,seizing_s,displacing_s,status"


def same_but_source(a: Trial, b: Trial) -> bool:
    return replace(a, id=None, source="import") == replace(b, id=None, source="import")


def test_export_then_import_gives_the_same_trials(store, tmp_path):
    trials = store.insert_many(paper_like_trials())
    trials.append(
        store.insert(Trial("=cmd|' /C calc'!A0", 1, "assisted", "page", T0 + 1e6, "aborted"))
    )
    text = export_csv(store.list())
    rows = list(csv.reader(io.StringIO(text)))
    assert tuple(rows[0]) == COLUMNS and len(rows) == len(trials) + 1
    assert rows[-1][1].startswith("'=")  # no formula for the spreadsheet to run
    other = type(store)(tmp_path / "other.sqlite3")
    imported = import_csv(other, text)
    assert len(imported) == len(trials)
    assert all(t.source == "import" for t in imported)
    for original, back in zip(trials, other.list(), strict=True):
        assert same_but_source(original, back)  # floats exactly, notes, operator
    other.close()


def test_a_minimal_file_imports():
    text = f"{HEADER}\nann,1,conventional,{T0},30.5,12.25,80,complete\n\n"
    (trial,) = parse_csv(text)
    assert (trial.operator, trial.set_index, trial.total_s) == ("ann", 1, 122.75)
    assert trial.source == "import" and trial.notes == ""


@pytest.mark.parametrize(
    ("row", "field"),
    [
        ("ann,x,conventional,1,30,12,80,complete", "set_index"),
        ("ann,1.5,conventional,1,30,12,80,complete", "set_index"),
        ("ann,1,teleop,1,30,12,80,complete", "mode"),
        ("ann,1,conventional,soon,30,12,80,complete", "started_at"),
        ("ann,1,conventional,1,-3,12,80,complete", "approaching_s"),
        ("ann,1,conventional,1,30,nan,80,complete", "seizing_s"),
        ("ann,1,conventional,1,30,12,,complete", "displacing_s"),
        ("ann,1,conventional,1,30,12,80,finished", "status"),
        (",1,conventional,1,30,12,80,complete", "operator"),
        ("ann,,conventional,1,30,12,80,complete", "set_index"),
    ],
)
def test_a_bad_row_is_refused_naming_row_and_field(row, field):
    good = "bob,1,assisted,1,20,10,60,complete"
    with pytest.raises(TrialError) as info:
        parse_csv(f"{HEADER}\n{good}\n{row}\n")
    assert info.value.field == field
    assert str(info.value).startswith(f"row 3: field {field!r}")


def test_every_bad_row_is_listed_and_nothing_is_stored(store):
    text = f"{HEADER}\nann,0,conventional,1,1,1,1,complete\nok,1,assisted,1,1,1,1,complete\n"
    text += "ann,1,x,1,1,1,1,complete\n"
    with pytest.raises(TrialError) as info:
        import_csv(store, text)
    assert "row 2: field 'set_index'" in str(info.value)
    assert "row 4: field 'mode'" in str(info.value)
    assert len(store) == 0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("operator,set_index,mode,started_at,status,speed\n", "row 1: unknown column 'speed'"),
        ("operator,set_index,mode,status\n", "row 1: column 'started_at' is missing"),
        ("operator,operator,set_index,mode,started_at,status\n", "more than once"),
        (f"{HEADER}\nann,1,conventional\n", "row 2: 3 cells, the header has 8"),
        (f"{HEADER},total_s\nann,1,conventional,1,1,1,1,complete,5.5\n", "row 2: field 'total_s'"),
        (f"{HEADER},source\nann,1,conventional,1,1,1,1,complete,web\n", "row 2: field 'source'"),
    ],
)
def test_bad_files_are_refused_with_the_place(text, message):
    with pytest.raises(TrialError, match=message.replace("(", r"\(")):
        parse_csv(text)


def test_importing_the_same_file_twice_is_refused_by_row(store):
    text = f"{HEADER}\nann,1,conventional,1,1,1,1,complete\nann,1,assisted,1,1,1,1,complete\n"
    import_csv(store, text)
    with pytest.raises(TrialError, match=r"row 2: .*already stored"):
        import_csv(store, text)
    assert len(store) == 2
