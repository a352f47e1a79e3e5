"""The audit log: every command, accepted or refused, in an append-only SQLite table.

After an incident the question is who commanded what, and when. `record` is called from
the asyncio event loop on every command, so it only queues the row; one writer thread
inserts queued rows in batches (one transaction every ~0.2 s or 200 rows), so a slow disk
delays the log, never the arm's stop command.

A command that is acknowledged must be on disk first: the row of an accepted command is
`durable`, written at once (a synchronous commit), and its caller waits for it (`wait`,
or `when_written` off the event loop) before it answers. Each row is chained to the one
before by a hash (audit_chain.py). Rows of callers without a valid token are recorded at
a bounded rate: a flood of them is summed up, not written one by one.
"""

from __future__ import annotations

import collections
import json
import logging
import sqlite3
import threading
import time
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from . import audit_chain
from .budget import MessageBudget
from .security import Principal

log = logging.getLogger(__name__)

BATCH_S = 0.2
BATCH_ROWS = 200
QUEUE_WARNING_ROWS = 10_000
CHANNELS = ("rest", "ws")
RESULTS = ("ok", "refused", "error")
UNAUTHENTICATED_ROWS_PER_S = 2.0  # with as many again in hand for a burst

_SCHEMA = """CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY, time_epoch_s REAL NOT NULL, time TEXT NOT NULL, principal TEXT,
    role TEXT, channel TEXT NOT NULL, command TEXT NOT NULL, params TEXT,
    result TEXT NOT NULL, detail TEXT, chain TEXT)"""
_INSERT = (
    f"INSERT INTO audit ({audit_chain.CONTENT}, chain) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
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
            # FULL: a committed row survives a power cut too, not only a crash.
            self._db.execute("PRAGMA synchronous=FULL")
            with self._db:
                self._db.execute(_SCHEMA)
                self._db.execute(audit_chain.META_SCHEMA)
                columns = {row[1] for row in self._db.execute("PRAGMA table_info(audit)")}
                if "chain" not in columns:  # a log from before the chain: it goes on chained
                    self._db.execute("ALTER TABLE audit ADD COLUMN chain TEXT")
            self._last_id, self._last_hash = audit_chain.chain_head(self._db)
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
        self._failed: list[tuple[int, int]] = []  # receipts (first, last) of failed batches
        self._waiters: list[tuple[int, Callable[[bool], None]]] = []
        self._unauthenticated = MessageBudget(UNAUTHENTICATED_ROWS_PER_S)
        self._unrecorded = 0  # unauthenticated attempts summed up in the next row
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
        durable: bool = False,
    ) -> int:
        """Queue one entry; `principal` None is an unauthenticated attempt. The receipt
        returned is for `wait` and `when_written`; a `durable` row is committed at once."""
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
                return 0
            # Stamped under the lock, so time order and id order agree across threads.
            now = time.time()
            row: Row = (now, _iso(now), name, role, channel, command, text, result, detail)
            self._queue.append(row)
            self._queued += 1
            receipt = self._queued
            self._urgent = self._urgent or durable
            if len(self._queue) > QUEUE_WARNING_ROWS and not self._warned_backlog:
                self._warned_backlog = True
                log.warning(
                    "audit log %s: %d rows queued; the disk is not keeping up",
                    self.path,
                    len(self._queue),
                )
            if durable or len(self._queue) == 1 or len(self._queue) >= BATCH_ROWS:
                self._cond.notify_all()
        return receipt

    def record_unauthenticated(self, channel: str, command: str, detail: str) -> None:
        """A refused attempt without a valid token, at most a few rows a second: the
        attempts over that are counted and named in the next row that is written."""
        with self._cond:
            if not self._unauthenticated.take():
                self._unrecorded += 1
                return
            unrecorded, self._unrecorded = self._unrecorded, 0
        if unrecorded:
            detail += f" (and {unrecorded} more unauthenticated attempts since the last row)"
        self.record(None, channel, command, None, "refused", detail)

    def receipt(self) -> int:
        """The receipt of the newest row queued: waiting for it waits for every row so far."""
        with self._cond:
            return self._queued

    def wait(self, receipt: int, timeout: float = 2.0) -> bool:
        """Whether the row of ``receipt`` (and every row before it) is on disk, waiting up
        to ``timeout`` s for it."""
        with self._cond:
            self._urgent = True
            self._cond.notify_all()
            done = self._cond.wait_for(lambda: self._done >= receipt, timeout)
            return done and not self._lost(receipt)

    def when_written(self, receipt: int, callback: Callable[[bool], None]) -> None:
        """Call ``callback(written)`` once the row of ``receipt`` is done with: at once if it
        is, else from the writer thread (so it must only hand over, e.g. to an event loop)."""
        with self._cond:
            if self._done < receipt:
                self._waiters.append((receipt, callback))
                self._urgent = True
                self._cond.notify_all()
                return
            written = not self._lost(receipt)
        callback(written)

    def prune(self, older_than_s: float) -> int:
        """Delete the rows older than ``older_than_s`` s (retention); how many. The last
        deleted row's id and hash are kept, so the chain is still checked from there."""
        cutoff = time.time() - older_than_s
        self.flush()
        with self._db_lock, self._db:
            self._check_open()
            row = self._db.execute(
                "SELECT id, chain FROM audit WHERE time_epoch_s < ? ORDER BY id DESC LIMIT 1",
                (cutoff,),
            ).fetchone()
            if row is None:
                return 0
            deleted = self._db.execute("DELETE FROM audit WHERE id <= ?", (row[0],)).rowcount
            meta = {"pruned_through_id": str(row[0]), "pruned_through_hash": row[1]}
            self._db.executemany(
                "INSERT OR REPLACE INTO audit_meta (key, value) VALUES (?, ?)",
                [(k, v or audit_chain.GENESIS) for k, v in meta.items()],
            )
        log.info("audit log %s: retention deleted %d rows up to id %d", self.path, deleted, row[0])
        return deleted

    def _lost(self, receipt: int) -> bool:
        return any(first <= receipt <= last for first, last in self._failed)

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
            written = self._write(batch)
            with self._cond:
                if not written:
                    self._failed.append((self._done + 1, self._done + len(batch)))
                self._done += len(batch)
                ready = [w for w in self._waiters if w[0] <= self._done]
                self._waiters = [w for w in self._waiters if w[0] > self._done]
                lost = {receipt: self._lost(receipt) for receipt, _ in ready}
                self._cond.notify_all()
            for receipt, callback in ready:
                callback(not lost[receipt])

    def _write(self, batch: list[Row]) -> bool:
        """Insert ``batch``, each row chained to the one before; whether it was written."""
        last_id, last_hash = self._last_id, self._last_hash
        rows = []
        for row in batch:
            last_id += 1
            content = (last_id, *row)
            last_hash = audit_chain.row_hash(last_hash, content)
            rows.append((*content, last_hash))
        try:
            with self._db_lock, self._db:
                self._db.executemany(_INSERT, rows)
        except Exception:
            # Keep the writer alive whatever went wrong: a dead writer would lose every later
            # row silently, and later rows may well be written once the disk recovers.
            log.exception("audit log %s: %d rows could not be written", self.path, len(batch))
            return False
        self._last_id, self._last_hash = last_id, last_hash
        return True


def _iso(epoch_s: float) -> str:
    stamp = datetime.fromtimestamp(epoch_s, UTC).isoformat(timespec="milliseconds")
    return stamp.replace("+00:00", "Z")


def _params_json(params: Mapping[str, Any]) -> str:
    try:
        return json.dumps(dict(params), default=str)
    except (TypeError, ValueError):  # keys JSON cannot have, or a reference cycle
        return json.dumps({str(k): str(v) for k, v in params.items()})
