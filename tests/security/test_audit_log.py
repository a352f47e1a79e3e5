"""Finding 7: nothing acknowledged is lost from the audit log, and an edited or deleted
row is found by `uw3hil audit verify`, which names it."""

from __future__ import annotations

import json
import sqlite3
from contextlib import closing
from pathlib import Path

import pytest

from backend.api.audit import AuditLog
from backend.api.security import Principal, Role
from rig.cli import main
from tests.backend.api.conftest import Api

ANN = Principal("ann", Role.OPERATOR)
ROWS = 30


def fill(path: Path, rows: int = ROWS) -> None:
    log = AuditLog(path)
    for i in range(rows):
        log.record(ANN, "rest", "teleop", {"i": i}, "ok")
    log.close()


def tamper(path: Path, sql: str, *args: object) -> None:
    with closing(sqlite3.connect(path)) as db, db:
        db.execute(sql, args)


def verify(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, dict]:
    status = main(["audit", "verify", "--db", str(path), "--json"])
    return status, json.loads(capsys.readouterr().out)


@pytest.fixture
def path(tmp_path: Path) -> Path:
    return tmp_path / "audit.sqlite3"


def test_an_untouched_log_is_intact(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fill(path)
    fill(path)  # reopened: the chain goes on where it was
    status, verdict = verify(path, capsys)
    assert status == 0 and verdict["intact"], verdict
    assert verdict["checked"] == 2 * ROWS and verdict["head"]["id"] == 2 * ROWS


def test_an_edited_row_is_named(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fill(path)
    tamper(path, "UPDATE audit SET principal = 'mallory' WHERE id = 17")
    status, verdict = verify(path, capsys)
    assert status == 1
    assert [p["row"] for p in verdict["problems"]] == [17]
    assert "edited" in verdict["problems"][0]["problem"]


def test_a_deleted_row_is_named(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fill(path)
    tamper(path, "DELETE FROM audit WHERE id IN (12, 13)")
    status, verdict = verify(path, capsys)
    assert status == 1
    assert [p["problem"] for p in verdict["problems"]] == ["rows 12-13 deleted (before row 14)"]


def test_a_rehashed_edit_still_breaks_the_chain(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Editing a row and giving it any other hash breaks the link to the next row."""
    fill(path)
    tamper(path, "UPDATE audit SET result = 'refused', chain = ? WHERE id = 5", "f" * 64)
    _, verdict = verify(path, capsys)
    assert [p["row"] for p in verdict["problems"]] == [5, 6]


def test_retention_keeps_the_rest_checkable(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fill(path)
    tamper(path, "UPDATE audit SET time_epoch_s = time_epoch_s - 400 * 86400 WHERE id <= 10")
    # (the edit itself breaks those rows' hashes; retention then removes exactly them)
    assert main(["audit", "prune", "--db", str(path), "--days", "365"]) == 0
    capsys.readouterr()
    status, verdict = verify(path, capsys)
    assert status == 0 and verdict["checked"] == ROWS - 10, verdict


def test_a_log_from_before_the_chain_goes_on_chained(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with closing(sqlite3.connect(path)) as db, db:
        db.execute(
            "CREATE TABLE audit (id INTEGER PRIMARY KEY, time_epoch_s REAL NOT NULL,"
            " time TEXT NOT NULL, principal TEXT, role TEXT, channel TEXT NOT NULL,"
            " command TEXT NOT NULL, params TEXT, result TEXT NOT NULL, detail TEXT)"
        )
        db.execute(
            "INSERT INTO audit VALUES (1, 0.0, 'then', 'ann', 'operator', 'rest',"
            " 'go', NULL, 'ok', NULL)"
        )
    fill(path, 5)
    status, verdict = verify(path, capsys)
    assert status == 0 and (verdict["unchained"], verdict["checked"]) == (1, 5), verdict


def test_an_acknowledged_command_is_on_disk_when_acknowledged(api: Api) -> None:
    """Read behind the writer's back, at once: no flush, no wait."""
    api.ready("op", "teleop")
    path = api.station.audit.path
    for i in range(5):
        velocities = [0.01 * (i + 1), 0, 0, 0, 0, 0]
        assert api.teleop(velocities).status_code == 200
        with closing(sqlite3.connect(path)) as db:
            rows = db.execute(
                "SELECT params FROM audit WHERE command = 'teleop' AND result = 'ok'"
            ).fetchall()
        assert json.loads(rows[-1][0])["velocities_rad_s"][0] == pytest.approx(velocities[0])
