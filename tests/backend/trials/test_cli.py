"""`uw3hil trials`: report, import and list, in-process through the real entry point."""

from __future__ import annotations

import json

import cv2
import numpy as np

from backend.trials import TrialStore
from backend.trials.csvio import export_csv
from rig.cli import main

from .conftest import paper_like_trials


def uw3hil(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["-q", *args])
    out, err = capsys.readouterr()
    return code, out, err


def paper_csv(tmp_path) -> str:
    path = tmp_path / "paper.csv"
    path.write_text(export_csv(paper_like_trials()), encoding="utf-8")
    return str(path)


def test_import_then_report_prints_table_3(tmp_path, capsys):
    db = str(tmp_path / "t.sqlite3")
    code, out, _ = uw3hil(capsys, "trials", "import", paper_csv(tmp_path), "--db", db)
    assert code == 0 and out.startswith("imported 24 trial(s)")
    code, out, _ = uw3hil(capsys, "trials", "report", "--db", db)
    assert code == 0
    lines = out.splitlines()
    assert lines[0].startswith("Mean step times (s) over 12 (operator, set) pairs")
    assert lines[2].split() == ["step", "conventional", "assisted", "reduction", "p"]
    assert lines[3].split()[:3] == ["approaching", "32.41", "26.38"]
    assert lines[6].split()[:3] == ["total", "130.92", "101.59"]
    assert lines[6].split()[3:5] == ["22.40", "%"]


def test_report_writes_figures_csv_and_json(tmp_path, capsys):
    db = str(tmp_path / "t.sqlite3")
    uw3hil(capsys, "trials", "import", paper_csv(tmp_path), "--db", db)
    svg, png, csv = (tmp_path / f"out.{kind}" for kind in ("svg", "png", "csv"))
    args = ["--svg", str(svg), "--png", str(png), "--csv", str(csv), "--json"]
    code, out, err = uw3hil(capsys, "trials", "report", "--db", db, *args)
    assert code == 0
    assert json.loads(out)["n_pairs"] == 12  # stdout stays pure JSON
    assert f"wrote {svg}" in err
    assert svg.read_bytes().lstrip().startswith(b"<?xml")
    image = cv2.imdecode(np.frombuffer(png.read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.ndim == 3
    assert csv.read_text().count("\n") == 25


def test_list(tmp_path, capsys):
    db = tmp_path / "t.sqlite3"
    store = TrialStore(db)
    store.insert_many(paper_like_trials(sets=1))
    store.close()
    code, out, err = uw3hil(capsys, "trials", "list", "--db", str(db))
    assert code == 0 and len(out.splitlines()) == 5 and "4 trial(s)" in err
    assert out.splitlines()[1].split()[1:4] == ["A", "1", "conventional"]
    code, out, _ = uw3hil(capsys, "trials", "list", "--db", str(db), "--json")
    assert [t["set_index"] for t in json.loads(out)] == [1, 1, 1, 1]


def test_errors_are_one_clean_line(tmp_path, capsys):
    code, _, err = uw3hil(capsys, "trials", "report", "--db", str(tmp_path / "none.sqlite3"))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "no trials database" in err
    bad = tmp_path / "bad.csv"
    bad.write_text("operator,set_index,mode,started_at,status\nann,one,assisted,1,aborted\n")
    code, _, err = uw3hil(capsys, "trials", "import", str(bad), "--db", str(tmp_path / "t.db"))
    assert code == 2 and "row 2: field 'set_index' must be an integer" in err
    assert "Traceback" not in err
