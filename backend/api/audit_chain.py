"""The audit log's hash chain, and the check of it (`uw3hil audit verify`).

Each row stores the SHA-256 of its own content and of the row before it. An edited row
then no longer matches its hash, and a deleted row leaves a gap in the ids that the next
row's hash cannot bridge. What the chain cannot show on its own is rows cut off the end:
for that, keep the head that `verify` prints (id and hash) somewhere the rig cannot
write, a ship's log book or a remote syslog (docs/security.md).

Rows written before the chain existed have no hash; they are counted, not judged.
Retention deletes the oldest rows and keeps the last deleted row's id and hash in
``audit_meta``, so the chain is checked from there on.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

GENESIS = "0" * 64
"""The hash before the first chained row."""

CONTENT = "id, time_epoch_s, time, principal, role, channel, command, params, result, detail"
META_SCHEMA = "CREATE TABLE IF NOT EXISTS audit_meta (key TEXT PRIMARY KEY, value TEXT)"


def row_hash(previous: str, content: Sequence[Any]) -> str:
    """The hash of one row: its content (in `CONTENT` order) after the previous hash."""
    text = json.dumps([previous, *content], separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def chain_start(db: sqlite3.Connection) -> tuple[int, str]:
    """(id, hash) the chain continues from: the last row deleted by retention, or none."""
    if not _has(db, "table", "audit_meta"):
        return 0, GENESIS
    meta = dict(db.execute("SELECT key, value FROM audit_meta").fetchall())
    return int(meta.get("pruned_through_id", 0)), meta.get("pruned_through_hash", GENESIS)


def chain_head(db: sqlite3.Connection) -> tuple[int, str]:
    """(id, hash) the next row chains on to."""
    row = db.execute("SELECT id, chain FROM audit ORDER BY id DESC LIMIT 1").fetchone()
    if row is None:
        return chain_start(db)
    return int(row[0]), row[1] or GENESIS


@dataclass
class Verdict:
    """What `verify` found: the rows it checked, and each problem with the row it is at."""

    checked: int = 0
    unchained: int = 0
    problems: list[tuple[int, str]] = field(default_factory=list)
    head: tuple[int, str] = (0, GENESIS)

    @property
    def intact(self) -> bool:
        return not self.problems


def _has(db: sqlite3.Connection, kind: str, name: str) -> bool:
    query = "SELECT 1 FROM sqlite_master WHERE type = ? AND name = ?"
    return db.execute(query, (kind, name)).fetchone() is not None


def verify(db: sqlite3.Connection) -> Verdict:
    if not _has(db, "table", "audit"):
        raise ValueError("not an audit log: it has no audit table")
    verdict = Verdict()
    last_id, last_hash = chain_start(db)
    chained = False
    columns = {row[1] for row in db.execute("PRAGMA table_info(audit)")}
    chain = "chain" if "chain" in columns else "NULL"  # a log from before the chain
    for row in db.execute(f"SELECT {CONTENT}, {chain} FROM audit ORDER BY id"):
        ident, content, stored = int(row[0]), row[:-1], row[-1]
        if stored is None:
            if chained:
                verdict.problems.append((ident, f"row {ident} has lost its hash"))
            else:
                verdict.unchained += 1
            last_id = ident
            continue
        chained = True
        verdict.checked += 1
        if ident != last_id + 1:
            first, end = last_id + 1, ident - 1
            missing = f"row {first}" if first == end else f"rows {first}-{end}"
            verdict.problems.append((ident, f"{missing} deleted (before row {ident})"))
        elif row_hash(last_hash, content) != stored:
            edited = f"row {ident} edited: its content does not match its hash"
            verdict.problems.append((ident, edited))
        # Go on from the stored hash, so one problem is reported once, not at every row after it.
        last_id, last_hash = ident, stored
    verdict.head = (last_id, last_hash)
    return verdict
