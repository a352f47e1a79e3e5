"""The audit log: what is written, in which order, that odd parameters never crash the
caller, and that it survives a restart."""

from __future__ import annotations

import logging
import math
import re
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import closing
from datetime import UTC, datetime
from pathlib import Path

import pytest

import backend.api.audit as audit_module
from backend.api.audit import AuditLog
from backend.api.security import Principal, Role
from protocol.timing import wait_until

ANN = Principal("ann", Role.OPERATOR)
VIC = Principal("vic", Role.VIEWER)
ISO_MS_Z = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z$")
BATCH_PLUS_MARGIN = audit_module.BATCH_ROWS + 50


def raw_query(db: Path, sql: str) -> list[tuple]:
    """Read the file as another process would, behind the writer's back."""
    with closing(sqlite3.connect(db)) as connection:
        return connection.execute(sql).fetchall()


@pytest.fixture
def db(tmp_path: Path) -> Path:
    return tmp_path / "audit.sqlite3"


@pytest.fixture
def audit(db: Path) -> Iterator[AuditLog]:
    log = AuditLog(db)
    yield log
    log.close()


def test_a_row_has_every_field(audit: AuditLog) -> None:
    before = time.time()
    audit.record(ANN, "rest", "go", {"speed": 0.5}, "ok", "started")
    after = time.time()
    [row] = audit.recent()
    assert set(row) == {
        "id",
        "time",
        "time_epoch_s",
        "principal",
        "role",
        "channel",
        "command",
        "params",
        "result",
        "detail",
    }
    assert isinstance(row["id"], int)
    assert before <= row["time_epoch_s"] <= after
    assert ISO_MS_Z.match(row["time"])
    parsed = datetime.fromisoformat(row["time"].replace("Z", "+00:00"))
    assert parsed.tzinfo == UTC
    assert abs(parsed.timestamp() - row["time_epoch_s"]) < 0.001
    assert (row["principal"], row["role"], row["channel"]) == ("ann", "operator", "rest")
    assert (row["command"], row["params"], row["result"], row["detail"]) == (
        "go",
        {"speed": 0.5},
        "ok",
        "started",
    )


def test_recent_is_newest_first_and_limited(audit: AuditLog) -> None:
    for i in range(5):
        audit.record(VIC, "ws", "stop", {"i": i}, "ok")
    rows = audit.recent()
    assert [r["params"]["i"] for r in rows] == [4, 3, 2, 1, 0]
    assert [r["id"] for r in rows] == sorted((r["id"] for r in rows), reverse=True)
    assert [r["params"]["i"] for r in audit.recent(limit=2)] == [4, 3]
    assert len(audit) == 5


def test_recent_refuses_a_bad_limit(audit: AuditLog) -> None:
    with pytest.raises(ValueError, match="limit"):
        audit.recent(0)


def test_no_params_and_no_detail_are_null(audit: AuditLog, db: Path) -> None:
    audit.record(ANN, "rest", "plan", None, "refused")
    [row] = audit.recent()
    assert row["params"] is None
    assert row["detail"] is None
    audit.flush()
    assert raw_query(db, "SELECT params, detail FROM audit") == [(None, None)]


def test_unauthenticated_attempts_have_no_principal(audit: AuditLog) -> None:
    audit.record(None, "ws", "connect", {"origin": "http://evil.example"}, "refused", "no token")
    [row] = audit.recent()
    assert row["principal"] is None and row["role"] is None
    assert (row["result"], row["detail"]) == ("refused", "no token")


def test_odd_params_do_not_crash(audit: AuditLog) -> None:
    audit.record(
        ANN,
        "ws",
        "teleop",
        {"velocities_rad_s": [math.nan, math.inf, -math.inf], "raw": b"\x00\xff", "n": {1, 2}},
        "error",
    )
    [row] = audit.recent()
    params = row["params"]
    assert math.isnan(params["velocities_rad_s"][0])
    assert params["velocities_rad_s"][1:] == [math.inf, -math.inf]
    assert params["raw"] == str(b"\x00\xff")
    assert params["n"] == str({1, 2})


def test_params_json_cannot_hold_are_stored_as_text(audit: AuditLog) -> None:
    cyclic: dict = {}
    cyclic["self"] = cyclic
    audit.record(ANN, "rest", "plan", {(1, 2): "tuple key"}, "error")
    audit.record(ANN, "rest", "plan", cyclic, "error")
    newer, older = audit.recent()
    assert older["params"] == {"(1, 2)": "tuple key"}
    assert newer["params"] == {"self": "{'self': {...}}"}


@pytest.mark.parametrize(
    ("channel", "result"), [("http", "ok"), ("rest", "denied"), ("REST", "ok")]
)
def test_unknown_channel_or_result_is_refused(audit: AuditLog, channel: str, result: str) -> None:
    with pytest.raises(ValueError, match="audit"):
        audit.record(ANN, channel, "go", None, result)
    assert len(audit) == 0


def test_rows_persist_across_a_reopen(db: Path) -> None:
    first = AuditLog(db)
    first.record(ANN, "rest", "enable", {}, "ok")
    first.close()
    second = AuditLog(db)
    try:
        second.record(VIC, "rest", "estop", {}, "ok")
        assert len(second) == 2
        assert [r["command"] for r in second.recent()] == ["estop", "enable"]
    finally:
        second.close()


def test_close_writes_what_is_queued_and_is_idempotent(db: Path) -> None:
    log = AuditLog(db)
    for i in range(450):  # more than two batches
        log.record(ANN, "ws", "teleop", {"i": i}, "ok")
    log.close()
    log.close()
    assert raw_query(db, "SELECT COUNT(*) FROM audit") == [(450,)]
    with pytest.raises(ValueError, match="closed"):
        log.recent()


def test_record_after_close_is_dropped_with_a_warning(
    db: Path, caplog: pytest.LogCaptureFixture
) -> None:
    log = AuditLog(db)
    log.close()
    with caplog.at_level(logging.WARNING, logger="backend.api.audit"):
        log.record(ANN, "rest", "go", None, "ok")
    assert "closed" in caplog.text
    assert raw_query(db, "SELECT COUNT(*) FROM audit") == [(0,)]


def test_the_database_uses_wal_and_the_documented_schema(audit: AuditLog, db: Path) -> None:
    audit.record(ANN, "rest", "go", None, "ok")
    audit.flush()
    assert raw_query(db, "PRAGMA journal_mode") == [("wal",)]
    columns = [(c[1], c[2], c[3]) for c in raw_query(db, "PRAGMA table_info(audit)")]
    assert columns == [
        ("id", "INTEGER", 0),
        ("time_epoch_s", "REAL", 1),
        ("time", "TEXT", 1),
        ("principal", "TEXT", 0),
        ("role", "TEXT", 0),
        ("channel", "TEXT", 1),
        ("command", "TEXT", 1),
        ("params", "TEXT", 0),
        ("result", "TEXT", 1),
        ("detail", "TEXT", 0),
        ("chain", "TEXT", 0),
    ]


def test_record_queues_the_row_and_the_writer_stores_every_one(audit: AuditLog, db: Path) -> None:
    """Recording hands the row to the writer (the time it takes is a benchmark figure,
    `audit_record_us_p50`); every queued row reaches the disk, read back by another
    connection."""
    for i in range(2000):
        audit.record(ANN, "ws", "teleop", {"i": i}, "ok")
    audit.flush()
    assert raw_query(db, "SELECT COUNT(*) FROM audit")[0][0] == 2000


def test_rows_reach_the_disk_without_a_flush(audit: AuditLog, db: Path) -> None:
    audit.record(ANN, "rest", "go", None, "ok")
    count = wait_until(lambda: raw_query(db, "SELECT COUNT(*) FROM audit")[0][0], 10.0, 0.05)
    assert count == 1, f"waited for the row to reach the disk without a flush: {count} rows"


def test_a_long_queue_warns_once(
    audit: AuditLog, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(audit_module, "QUEUE_WARNING_ROWS", 5)
    with audit._db_lock, caplog.at_level(logging.WARNING, logger="backend.api.audit"):
        # The writer cannot write while the database is held: the queue grows.
        for i in range(BATCH_PLUS_MARGIN):
            audit.record(ANN, "ws", "teleop", {"i": i}, "ok")
    warnings = [r for r in caplog.records if "not keeping up" in r.getMessage()]
    assert len(warnings) == 1
    assert len(audit) == BATCH_PLUS_MARGIN


def test_record_from_many_threads(audit: AuditLog) -> None:
    threads_n, each = 16, 100
    start = threading.Barrier(threads_n)

    def write(k: int) -> None:
        start.wait()
        for i in range(each):
            audit.record(Principal(f"p{k}", Role.OPERATOR), "ws", "teleop", {"k": k, "i": i}, "ok")

    threads = [threading.Thread(target=write, args=(k,)) for k in range(threads_n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rows = audit.recent(limit=threads_n * each + 10)
    assert len(rows) == threads_n * each
    assert {(r["params"]["k"], r["params"]["i"]) for r in rows} == {
        (k, i) for k in range(threads_n) for i in range(each)
    }
    # Within one thread, order is kept; and time order agrees with id order overall.
    for k in range(threads_n):
        mine = [r["params"]["i"] for r in reversed(rows) if r["principal"] == f"p{k}"]
        assert mine == list(range(each))
    times = [r["time_epoch_s"] for r in reversed(rows)]
    assert times == sorted(times)


def test_a_missing_directory_is_named(tmp_path: Path) -> None:
    path = tmp_path / "nope" / "audit.sqlite3"
    with pytest.raises(OSError, match=re.escape(str(path))):
        AuditLog(path)


def test_a_directory_as_the_database_is_named(tmp_path: Path) -> None:
    with pytest.raises(OSError, match=re.escape(str(tmp_path))):
        AuditLog(tmp_path)


def test_a_file_that_is_not_sqlite_is_named(tmp_path: Path) -> None:
    path = tmp_path / "audit.sqlite3"
    path.write_bytes(b"this is not a database, just some text " * 100)
    with pytest.raises(ValueError, match=re.escape(str(path))):
        AuditLog(path)
