"""Trial records in SQLite: one row per run of the cable gripping task (paper, Sec. 5).

A trial stores step *durations*, not end times: Table 3 and Figure 12 are about durations,
and a duration survives a CSV round trip exactly where ``end - start`` of two epoch
stamps would not. The step end times are ``started_at`` plus the running sum.

Every record, from the recorder, an import or a caller, passes `validate_trial`, which
refuses a missing or wrong field by name: a study's figures are only as good as its rows.
"""

from __future__ import annotations

import math
import re
import sqlite3
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

MODES = ("conventional", "assisted")
SOURCES = ("page", "runner", "import")
STATUSES = ("running", "complete", "aborted")
STEPS = ("approaching", "seizing", "displacing")
STEP_FIELDS = tuple(f"{step}_s" for step in STEPS)
REQUIRED = ("operator", "set_index", "mode", "source", "started_at", "status")
FIELDS = ("id", *REQUIRED[:5], *STEP_FIELDS, "status", "ended_at", "utc_offset", "notes")

MAX_OPERATOR_CHARS = 64
MAX_NOTES_CHARS = 2000
MAX_SET_INDEX = 10_000
MAX_STEP_S = 86_400.0  # a step longer than a day is a typo, not a trial
END_TOLERANCE_S = 1e-6  # ended_at may round a hair below started_at + the steps
TOTAL_TOLERANCE = 1e-6  # total_s from a caller: relative, for what float sums round off
# The offset from UTC of the clock the trial was timed by, as ISO 8601 writes it; the
# times themselves are always epoch seconds, this only keeps where they were taken.
UTC_OFFSET = re.compile(r"[+-](0\d|1[0-4]):[0-5]\d")

_SCHEMA = """CREATE TABLE IF NOT EXISTS trials (
    id INTEGER PRIMARY KEY, operator TEXT NOT NULL,
    set_index INTEGER NOT NULL CHECK (set_index >= 1),
    mode TEXT NOT NULL CHECK (mode IN ('conventional', 'assisted')),
    source TEXT NOT NULL CHECK (source IN ('page', 'runner', 'import')),
    started_at REAL NOT NULL, approaching_s REAL, seizing_s REAL, displacing_s REAL,
    status TEXT NOT NULL CHECK (status IN ('running', 'complete', 'aborted')),
    ended_at REAL, utc_offset TEXT, notes TEXT NOT NULL DEFAULT '',
    UNIQUE (operator, set_index, mode, started_at))"""
_COLUMNS = ", ".join(FIELDS)
_WRITTEN = FIELDS[1:]  # every column but the id SQLite assigns
_INSERT = f"INSERT INTO trials ({', '.join(_WRITTEN)}) VALUES ({', '.join('?' * len(_WRITTEN))})"
_UPDATE = f"UPDATE trials SET {', '.join(f'{n}=?' for n in _WRITTEN)} WHERE id=?"
SCHEMA_VERSION = 2  # 2: utc_offset


class TrialError(ValueError):
    """A trial record with a missing or wrong field; `field` names it (None: the record)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class Trial:
    """One run of the task. Times in s; `started_at`, `ended_at` epoch s (UTC);
    `utc_offset` the zone they were given in ("+01:00"), None where none was given."""

    operator: str
    set_index: int
    mode: str
    source: str
    started_at: float
    status: str
    approaching_s: float | None = None
    seizing_s: float | None = None
    displacing_s: float | None = None
    ended_at: float | None = None
    utc_offset: str | None = None
    notes: str = ""
    id: int | None = None

    def durations(self) -> dict[str, float | None]:
        """Step name -> duration, s (None: not reached)."""
        return {step: getattr(self, f"{step}_s") for step in STEPS}

    @property
    def total_s(self) -> float | None:
        values = list(self.durations().values())
        return None if None in values else math.fsum(values)  # type: ignore[arg-type]

    def step_end_at(self, step: str) -> float | None:
        """The epoch time the step ended: its switch event."""
        durations = list(self.durations().values())[: STEPS.index(step) + 1]
        if None in durations:
            return None
        return self.started_at + math.fsum(durations)  # type: ignore[arg-type]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self) | {"total_s": self.total_s}


def validate_trial(record: Mapping[str, Any], where: str = "trial") -> Trial:
    """The record as a `Trial`, or a `TrialError` naming the first wrong field."""
    unknown = sorted(set(record) - set(FIELDS) - {"total_s"})
    if unknown:
        raise TrialError(
            f"{where}: unknown field {unknown[0]!r}; the fields are {', '.join(FIELDS)}",
            unknown[0],
        )
    for name in REQUIRED:
        if record.get(name) is None:
            raise TrialError(f"{where}: field {name!r} is missing", name)
    values = {name: _check(name, record.get(name), where) for name in FIELDS}
    trial = Trial(**values)
    _check_consistent(trial, where)
    if record.get("total_s") is not None:
        check_total(trial, record["total_s"], where)
    return trial


def _check(name: str, value: Any, where: str) -> Any:
    """``value`` as field ``name`` keeps it, or TrialError saying what the field takes."""

    def wrong(why: str) -> TrialError:
        return TrialError(f"{where}: field {name!r} {why}, got {value!r}", name)

    if name == "operator":
        return _operator(value, wrong)
    if name in ("set_index", "id"):
        return _index(name, value, wrong)
    choices = {"mode": MODES, "source": SOURCES, "status": STATUSES}.get(name)
    if choices is not None:
        if value not in choices:
            raise wrong("must be one of " + ", ".join(repr(c) for c in choices))
        return value
    if name == "notes":
        return _notes(value, wrong)
    if name == "utc_offset":
        if value is not None and (not isinstance(value, str) or not UTC_OFFSET.fullmatch(value)):
            raise wrong("must be an offset from UTC as ISO 8601 writes it, +HH:MM or -HH:MM")
        return value
    return _seconds(name, value, wrong)  # started_at, ended_at (epoch s), the steps (s)


Wrong = Callable[[str], TrialError]


def _operator(value: Any, wrong: Wrong) -> str:
    if not isinstance(value, str) or not value.strip():
        raise wrong("must be a non-empty name")
    if len(value) > MAX_OPERATOR_CHARS or not value.isprintable():
        raise wrong(f"must be printable, at most {MAX_OPERATOR_CHARS} characters")
    return value.strip()


def _index(name: str, value: Any, wrong: Wrong) -> int | None:
    if value is None and name == "id":
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise wrong("must be an integer")
    low, high = (1, MAX_SET_INDEX) if name == "set_index" else (1, 2**63 - 1)
    if not low <= value <= high:
        raise wrong(f"must lie in {low}..{high}")
    return value


def _notes(value: Any, wrong: Wrong) -> str:
    if value is None:
        return ""
    if not isinstance(value, str) or len(value) > MAX_NOTES_CHARS:
        raise wrong(f"must be text of at most {MAX_NOTES_CHARS} characters")
    return value


def _seconds(name: str, value: Any, wrong: Wrong) -> float | None:
    if value is None and name != "started_at":
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise wrong("must be a finite number of seconds")
    if value < 0.0:
        raise wrong("must not be negative")
    if name in STEP_FIELDS and value > MAX_STEP_S:
        raise wrong(f"must be at most {MAX_STEP_S:.0f} s")
    return float(value)


def _check_consistent(trial: Trial, where: str) -> None:
    """Steps end in order, and the status agrees with how far the trial got."""
    durations = trial.durations()
    missing = None
    for step, value in durations.items():
        name = f"{step}_s"
        if value is None:
            missing = missing or name
        elif missing is not None:
            raise TrialError(f"{where}: field {name!r} is given but {missing!r} is not", name)
    if trial.status == "complete" and missing is not None:
        raise TrialError(f"{where}: field {missing!r} is missing for a complete trial", missing)
    if trial.status == "running":
        if trial.displacing_s is not None:
            raise TrialError(
                f"{where}: field 'status' is 'running' but every step has ended", "status"
            )
        if trial.ended_at is not None:
            raise TrialError(f"{where}: field 'ended_at' is set on a running trial", "ended_at")
    if trial.ended_at is not None:
        last = trial.started_at + math.fsum(v for v in durations.values() if v is not None)
        if trial.ended_at < last - END_TOLERANCE_S:
            raise TrialError(
                f"{where}: field 'ended_at' ({trial.ended_at}) is before the last step "
                f"ended ({last})",
                "ended_at",
            )


def check_total(trial: Trial, total: Any, where: str, tolerance_s: float | None = None) -> None:
    """A given total_s has to agree with the steps it sums: within ``tolerance_s`` (a file
    of rounded cells knows its own), else within what float sums round off."""
    total = _check("total_s", total, where)
    allowed = TOTAL_TOLERANCE * max(1.0, total) if tolerance_s is None else tolerance_s
    if trial.total_s is None or abs(total - trial.total_s) > allowed:
        steps = "no sum: not every step is given" if trial.total_s is None else trial.total_s
        within = "" if tolerance_s is None else f", to within {tolerance_s:.3g} s"
        raise TrialError(
            f"{where}: field 'total_s' ({total}) is not the sum of the steps ({steps}{within})",
            "total_s",
        )


class TrialStore:
    """The trials table of one SQLite file, safe to share between threads."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"trials {self.path}: directory {self.path.parent} missing")
        try:
            self._db = sqlite3.connect(self.path, check_same_thread=False)
        except sqlite3.Error as exc:
            raise OSError(f"trials {self.path} cannot be opened: {exc}") from None
        try:
            # WAL with synchronous=NORMAL: a boundary written from the event loop does not
            # wait for an fsync, and a crash loses at most the last commit, never the file.
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            with self._db:
                self._db.execute(_SCHEMA)
                _upgrade(self._db)
                self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        except sqlite3.Error as exc:
            self._db.close()
            raise ValueError(f"trials {self.path} is not a usable SQLite file: {exc}") from None
        self._lock = threading.Lock()

    def insert(self, trial: Trial | Mapping[str, Any]) -> Trial:
        """Validate and store a new trial; the stored one, with its id."""
        return self.insert_many([trial])[0]

    def insert_many(
        self, trials: Iterable[Trial | Mapping[str, Any]], labels: Sequence[str] | None = None
    ) -> list[Trial]:
        """All or nothing: one refused trial (or a duplicate) stores none of them.

        ``labels`` name each trial in a refusal ("row 7" for a CSV); default "trial N".
        """
        records = list(trials)
        names = labels or [f"trial {i + 1}" for i in range(len(records))]
        checked = [self._validated(t, name) for t, name in zip(records, names, strict=True)]
        stored = []
        with self._lock, self._db:
            for name, trial in zip(names, checked, strict=True):
                duplicate = self._db.execute(
                    "SELECT id FROM trials WHERE operator=? AND set_index=? AND mode=? "
                    "AND started_at=?",
                    (trial.operator, trial.set_index, trial.mode, trial.started_at),
                ).fetchone()
                if duplicate is not None:
                    raise TrialError(
                        f"{name}: {trial.operator} set {trial.set_index} {trial.mode} "
                        f"started at {trial.started_at} is already stored (id {duplicate[0]})",
                        "started_at",
                    )
                row = asdict(trial)
                cursor = self._db.execute(_INSERT, [row[n] for n in _WRITTEN])
                stored.append(replace(trial, id=cursor.lastrowid))
        return stored

    def update(self, trial: Trial) -> Trial:
        """Write a stored trial's new state (the recorder, at each switch event)."""
        if trial.id is None:
            raise TrialError("trial: field 'id' is missing: only a stored trial is updated", "id")
        trial = self._validated(trial, f"trial {trial.id}")
        row = asdict(trial)
        with self._lock, self._db:
            cursor = self._db.execute(_UPDATE, [row[n] for n in _WRITTEN] + [trial.id])
        if cursor.rowcount != 1:
            raise TrialError(f"trial {trial.id} is not in {self.path}", "id")
        return trial

    def get(self, trial_id: int) -> Trial | None:
        found = self._select(["id=?"], [trial_id])
        return found[0] if found else None

    def list(
        self, status: str | None = None, mode: str | None = None, operator: str | None = None
    ) -> list[Trial]:
        """Trials oldest first, optionally only those of one status, mode or operator."""
        clauses, values = [], []
        for column, value in (("status", status), ("mode", mode), ("operator", operator)):
            if value is not None:
                clauses.append(f"{column}=?")
                values.append(value)
        return self._select(clauses, values)

    def _select(self, clauses: Sequence[str], values: Sequence[Any]) -> list[Trial]:
        sql = f"SELECT {_COLUMNS} FROM trials"
        if clauses:
            sql += " WHERE " + " AND ".join(clauses)
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY started_at, id", list(values)).fetchall()
        return [Trial(**dict(zip(FIELDS, row, strict=True))) for row in rows]

    def __len__(self) -> int:
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM trials").fetchone()[0]

    def close(self) -> None:
        with self._lock:
            self._db.close()

    @staticmethod
    def _validated(trial: Trial | Mapping[str, Any], where: str) -> Trial:
        record = asdict(trial) if isinstance(trial, Trial) else trial
        return validate_trial(record, where)


def _upgrade(db: sqlite3.Connection) -> None:
    """A file of an earlier schema gains the columns added since; its rows keep their data."""
    columns = {row[1] for row in db.execute("PRAGMA table_info(trials)")}
    if "utc_offset" not in columns:  # schema 1
        db.execute("ALTER TABLE trials ADD COLUMN utc_offset TEXT")
