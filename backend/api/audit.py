"""The audit log: every command, accepted or refused, in an append-only SQLite table.

After an incident the question is who commanded what, and when. `record` is called from
the asyncio event loop on every command, so it only queues the row; one writer thread
inserts queued rows in batches (one transaction every ~0.2 s or 200 rows), so a slow disk
delays the log, never the arm's stop command.
"""

from __future__ import annotations

import collections
import json
import logging
import sqlite3
import threading
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .security import Principal

log = logging.getLogger(__name__)

BATCH_S = 0.2
BATCH_ROWS = 200
QUEUE_WARNING_ROWS = 10_000
CHANNELS = ("rest", "ws")
RESULTS = ("ok", "refused", "error")

_SCHEMA = """CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY, time_epoch_s REAL NOT NULL, time TEXT NOT NULL, principal TEXT,
    role TEXT, channel TEXT NOT NULL, command TEXT NOT NULL, params TEXT,
    result TEXT NOT NULL, detail TEXT)"""
_INSERT = (
    "INSERT INTO audit (time_epoch_s, time, principal, role, channel, command, params, "
    "result, detail) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)"
)
_COLUMNS = "id, time, time_epoch_s, principal, role, channel, command, params, result, detail"

Row = tuple[float, str, str | None, str | None, str, str, str | None, str, str | None]


class AuditLog:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"audit log {self.path}: directory {self.path.parent} missing")
        try:
            # One connection, shared by the writer thread and readers under self._db_lock.
            self._db = sqlite3.connect(self.path, check_same_thread=False)
        except sqlite3.Error as exc:
            raise OSError(f"audit log {self.path} cannot be opened: {exc}") from None
        try:
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self._db.execute("PRAGMA synchronous=NORMAL")  # WAL: durable enough, never torn
            with self._db:
                self._db.execute(_SCHEMA)
        except sqlite3.Error as exc:
            self._db.close()
            raise ValueError(f"audit log {self.path} is not a usable SQLite file: {exc}") from None
        if mode.lower() != "wal":
            log.warning("audit log %s: journal mode is %s, not WAL", self.path, mode)
        self._db_lock = threading.Lock()
        self._cond = threading.Condition()
        self._queue: collections.deque[Row] = collections.deque()
        self._queued = 0  # rows ever queued
        self._done = 0  # rows the writer has finished with (written, or failed and logged)
        self._urgent = False  # a flush is waiting: commit now, do not wait out the batch
        self._closing = False
        self._closed = False
        self._warned_backlog = False
        self._writer = threading.Thread(target=self._run, name="audit-writer", daemon=True)
        self._writer.start()

    def record(
        self,
        principal: Principal | None,
        channel: str,
        command: str,
        params: Mapping[str, Any] | None,
        result: str,
        detail: str | None = None,
    ) -> None:
        """Queue one entry; `principal` None is an unauthenticated attempt."""
        if channel not in CHANNELS:
            raise ValueError(f"audit channel must be one of {CHANNELS}, got {channel!r}")
        if result not in RESULTS:
            raise ValueError(f"audit result must be one of {RESULTS}, got {result!r}")
        name = principal.name if principal else None
        role = principal.role.value if principal else None
        text = None if params is None else _params_json(params)
        with self._cond:
            if self._closing:
                log.warning("audit log %s is closed; dropped %s %s", self.path, channel, command)
                return
            # Stamped under the lock, so time order and id order agree across threads.
            now = time.time()
            row: Row = (now, _iso(now), name, role, channel, command, text, result, detail)
            self._queue.append(row)
            self._queued += 1
            if len(self._queue) > QUEUE_WARNING_ROWS and not self._warned_backlog:
                self._warned_backlog = True
                log.warning(
                    "audit log %s: %d rows queued; the disk is not keeping up",
                    self.path,
                    len(self._queue),
                )
            if len(self._queue) == 1 or len(self._queue) >= BATCH_ROWS:
                self._cond.notify_all()

    def flush(self, timeout: float = 2.0) -> None:
        """Wait until every row queued before this call is written (or `timeout` passes)."""
        with self._cond:
            target = self._queued
            self._urgent = True
            self._cond.notify_all()
            if not self._cond.wait_for(lambda: self._done >= target, timeout):
                log.warning("audit log %s: flush timed out after %.1f s", self.path, timeout)

    def recent(self, limit: int = 100) -> list[dict[str, Any]]:
        """The newest `limit` entries, newest first."""
        if limit < 1:
            raise ValueError(f"limit must be >= 1, got {limit}")
        self.flush()
        with self._db_lock:
            self._check_open()
            rows = self._db.execute(
                f"SELECT {_COLUMNS} FROM audit ORDER BY id DESC LIMIT ?", (limit,)
            ).fetchall()
        keys = [c.strip() for c in _COLUMNS.split(",")]
        entries = [dict(zip(keys, row, strict=True)) for row in rows]
        for entry in entries:
            if entry["params"] is not None:
                entry["params"] = json.loads(entry["params"])
        return entries

    def close(self) -> None:
        """Write what is queued, stop the writer and close the database. Idempotent."""
        with self._cond:
            if self._closing:
                already = True
            else:
                already = False
                self._closing = True
                self._cond.notify_all()
        if already:
            self._writer.join()
            return
        self._writer.join()
        with self._db_lock:
            self._db.close()
            self._closed = True

    def __len__(self) -> int:
        self.flush()
        with self._db_lock:
            self._check_open()
            return self._db.execute("SELECT COUNT(*) FROM audit").fetchone()[0]

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"audit log {self.path} is closed")

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._closing)
                if not self._queue:
                    return  # closing, and everything is written
                deadline = time.monotonic() + BATCH_S
                while len(self._queue) < BATCH_ROWS and not (self._urgent or self._closing):
                    remaining = deadline - time.monotonic()
                    if remaining <= 0.0:
                        break
                    self._cond.wait(remaining)
                n = min(len(self._queue), BATCH_ROWS)
                batch = [self._queue.popleft() for _ in range(n)]
                if not self._queue:
                    self._urgent = False
            self._write(batch)
            with self._cond:
                self._done += len(batch)
                self._cond.notify_all()

    def _write(self, batch: list[Row]) -> None:
        try:
            with self._db_lock, self._db:
                self._db.executemany(_INSERT, batch)
        except Exception:
            # Keep the writer alive whatever went wrong: a dead writer would lose every later
            # row silently, and later rows may well be written once the disk recovers.
            log.exception("audit log %s: %d rows could not be written", self.path, len(batch))


def _iso(epoch_s: float) -> str:
    stamp = datetime.fromtimestamp(epoch_s, UTC).isoformat(timespec="milliseconds")
    return stamp.replace("+00:00", "Z")


def _params_json(params: Mapping[str, Any]) -> str:
    try:
        return json.dumps(dict(params), default=str)
    except (TypeError, ValueError):  # keys JSON cannot have, or a reference cycle
        return json.dumps({str(k): str(v) for k, v in params.items()})
