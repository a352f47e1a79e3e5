"""Trials typed in a spreadsheet and exported as it exports them: ISO 8601 times, cells
shown to two decimals, a total the spreadsheet summed from its unrounded steps."""

from __future__ import annotations

import csv
import io
import sqlite3
from datetime import UTC, datetime, timedelta, timezone

import numpy as np
import pytest
from scipy import stats as scipy_stats

from backend.trials import TrialError, TrialStore, table3
from backend.trials.csvio import export_csv, import_csv, parse_csv
from rig.cli import main

HEADER = "operator,set_index,mode,started_at,approaching_s,seizing_s,displacing_s,total_s,status"
# Step times to three decimals, as a stopwatch gave them; the sheet shows two.
STOPWATCH = {
    ("ann", 1): ((31.204, 12.357, 81.113), (26.408, 9.964, 62.207)),
    ("ann", 2): ((29.876, 11.995, 78.342), (24.115, 10.236, 60.874)),
    ("bob", 1): ((34.555, 13.604, 85.019), (27.333, 11.085, 66.495)),
    ("bob", 2): ((33.018, 12.726, 79.885), (25.997, 10.404, 63.118)),
    ("cy", 1): ((30.442, 14.115, 83.565), (26.885, 9.736, 64.455)),
    ("cy", 2): ((32.663, 12.005, 80.725), (25.006, 10.907, 61.745)),
}
MODES = ("conventional", "assisted")


def sheet_rows(zone: str = "+00:00") -> list[str]:
    rows, start = [], datetime(2026, 12, 1, 10, 1, tzinfo=UTC)
    for n, ((operator, set_index), modes) in enumerate(STOPWATCH.items()):
        for mode, steps in zip(MODES, modes, strict=True):
            at = (start + timedelta(minutes=10 * n + 5 * MODES.index(mode))).isoformat()
            at = at.replace("+00:00", zone)
            shown = ",".join(f"{s:.2f}" for s in steps)
            rows.append(f"{operator},{set_index},{mode},{at},{shown},{sum(steps):.2f},complete")
    return rows


def sheet(zone: str = "+00:00") -> str:
    return "\n".join([HEADER, *sheet_rows(zone)]) + "\n"


def test_some_rows_total_off_the_sum_of_their_shown_steps():
    # The file's premise: rounding makes some totals disagree with the shown steps' sum.
    off = [
        row
        for row in csv.DictReader(io.StringIO(sheet()))
        if float(row["total_s"])
        != sum(float(row[f"{s}_s"]) for s in ("approaching", "seizing", "displacing"))
    ]
    assert off


def test_a_spreadsheet_export_imports_with_its_times_and_zone():
    trials = parse_csv(sheet("+01:00"))
    assert len(trials) == 12
    first = trials[0]
    # 10:01 at UTC+01:00 is 09:01 UTC; the offset is kept with the trial.
    assert first.started_at == datetime(2026, 12, 1, 9, 1, tzinfo=UTC).timestamp()
    assert first.utc_offset == "+01:00"
    assert first.approaching_s == 31.20  # the cell as shown, not the stopwatch's 31.204


def test_iso_times_without_a_zone_are_utc_and_stored_without_one():
    text = f"{HEADER}\nann,1,conventional,2026-12-01 10:01:00,30.5,12.25,80,122.75,complete\n"
    (trial,) = parse_csv(text)
    assert trial.started_at == datetime(2026, 12, 1, 10, 1, tzinfo=UTC).timestamp()
    assert trial.utc_offset is None


def test_the_zone_survives_the_store_and_an_export(tmp_path):
    store = TrialStore(tmp_path / "t.sqlite3")
    import_csv(store, sheet("-03:30"))
    assert {t.utc_offset for t in store.list()} == {"-03:30"}
    again = parse_csv(export_csv(store.list()))
    assert [(t.started_at, t.utc_offset) for t in again] == [
        (t.started_at, t.utc_offset) for t in store.list()
    ]
    store.close()


def test_report_matches_scipy_on_the_typed_data(tmp_path, capsys):
    path = tmp_path / "sheet.csv"
    path.write_text(sheet(), encoding="utf-8")
    db = str(tmp_path / "t.sqlite3")
    assert main(["-q", "trials", "import", str(path), "--db", db]) == 0
    assert "imported 12 trial(s)" in capsys.readouterr().out
    store = TrialStore(db)
    table = table3(store.list())
    store.close()
    # The oracle reads the same file with the csv module, the cells as shown.
    rows = list(csv.DictReader(io.StringIO(sheet())))
    for step in ("approaching", "seizing", "displacing"):
        by_mode = {
            mode: np.array([float(r[f"{step}_s"]) for r in rows if r["mode"] == mode])
            for mode in MODES
        }
        row = table.row(step)
        assert row.mean_conventional_s == pytest.approx(by_mode["conventional"].mean(), abs=1e-9)
        assert row.mean_assisted_s == pytest.approx(by_mode["assisted"].mean(), abs=1e-9)
        expected = scipy_stats.ttest_rel(by_mode["conventional"], by_mode["assisted"])
        assert row.p == pytest.approx(expected.pvalue, rel=1e-9)


@pytest.mark.parametrize(
    ("row", "field", "words"),
    [
        # A total off by more than the cells' rounding can explain.
        ("ann,1,conventional,1,30.50,12.25,80.00,122.80,complete", "total_s", "within 0.02 s"),
        # Four decimals shown: the cells are 0.0001 s units, and 0.001 s off is too far.
        ("ann,1,conventional,1,30.5,12.25,80,122.7510,complete", "total_s", "not the sum"),
        ("ann,1,conventional,1st of Dec,30,12,80,122,complete", "started_at", "ISO 8601"),
        ("ann,1,conventional,2026-13-01T10:01:00,30,12,80,122,complete", "started_at", "ISO 8601"),
    ],
)
def test_wrong_totals_and_times_are_refused_saying_what_is_allowed(row, field, words):
    with pytest.raises(TrialError) as info:
        parse_csv(f"{HEADER}\n{row}\n")
    assert info.value.field == field
    assert words in str(info.value)


def test_times_of_one_trial_in_two_zones_are_refused():
    header = HEADER + ",ended_at"
    row = (
        "ann,1,conventional,2026-12-01T10:01:00+01:00,30,12,80,122,complete,"
        "2026-12-01T09:05:00+00:00"
    )
    with pytest.raises(TrialError, match="give them in one zone") as info:
        parse_csv(f"{header}\n{row}\n")
    assert info.value.field == "ended_at"


def test_a_zoneless_time_beside_a_given_offset_is_refused():
    header = HEADER + ",utc_offset"
    row = "ann,1,conventional,2026-12-01T10:01:00,30,12,80,122,complete,+02:00"
    with pytest.raises(TrialError, match=r"write it with its offset, e\.g\. .*\+02:00"):
        parse_csv(f"{header}\n{row}\n")


def test_a_store_of_the_first_schema_gains_the_offset_and_keeps_its_rows(tmp_path):
    path = tmp_path / "old.sqlite3"
    db = sqlite3.connect(path)
    db.execute(
        "CREATE TABLE trials (id INTEGER PRIMARY KEY, operator TEXT NOT NULL, "
        "set_index INTEGER NOT NULL, mode TEXT NOT NULL, source TEXT NOT NULL, "
        "started_at REAL NOT NULL, approaching_s REAL, seizing_s REAL, displacing_s REAL, "
        "status TEXT NOT NULL, ended_at REAL, notes TEXT NOT NULL DEFAULT '', "
        "UNIQUE (operator, set_index, mode, started_at))"
    )
    db.execute(
        "INSERT INTO trials (operator, set_index, mode, source, started_at, approaching_s, "
        "seizing_s, displacing_s, status, notes) VALUES "
        "('ann', 1, 'assisted', 'page', 5.0, 1.0, 2.0, 3.0, 'complete', 'kept')"
    )
    db.commit()
    db.execute("PRAGMA user_version=1")
    db.close()
    store = TrialStore(path)
    (trial,) = store.list()
    assert (trial.operator, trial.total_s, trial.notes, trial.utc_offset) == (
        "ann",
        6.0,
        "kept",
        None,
    )
    zone = timezone(timedelta(hours=2))
    at = datetime(2026, 12, 1, tzinfo=zone).isoformat()
    text = f"{HEADER}\nbob,1,assisted,{at},1,2,3,6,complete\n"
    (added,) = import_csv(store, text)
    assert store.get(added.id).utc_offset == "+02:00"
    store.close()
