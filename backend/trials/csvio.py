"""Trials as CSV: export for a spreadsheet or a statistics package, import of runs timed
elsewhere (a stopwatch, another rig, the paper's own sets).

One row per trial, a header row first. Times are written with Python's shortest exact
float repr, so export -> import gives back the same numbers. An exported file imports
as it is: `id` and `source` are checked and then replaced (new ids, source "import"), and
`total_s` must equal the sum of the steps to within the file's own precision: a
spreadsheet that shows two decimals sums the unrounded steps, so its total may differ
from the sum of the shown ones by up to half a unit of the last digit per cell.

`started_at` and `ended_at` are epoch seconds or ISO 8601 times as a spreadsheet writes
them (``2026-12-01T10:01:00+00:00``, ``2026-12-01 10:01:00``). The offset of a zoned
time is stored in `utc_offset`; a time without one is taken as UTC and stored without.

Text cells that a spreadsheet would run as a formula (=, +, -, @ first) are written with
a leading apostrophe, and the import removes it: an operator name typed on the page must
not become a formula on the analyst's machine.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from dataclasses import asdict, replace
from datetime import UTC, datetime
from decimal import Decimal, InvalidOperation
from typing import Any

from .store import (
    FIELDS,
    REQUIRED,
    STEP_FIELDS,
    Trial,
    TrialError,
    TrialStore,
    check_total,
    validate_trial,
)

COLUMNS = (*FIELDS[:9], "total_s", *FIELDS[9:])
INTEGERS = frozenset({"id", "set_index"})
TIMES = frozenset({"started_at", "ended_at"})
NO_ZONE = ""  # an ISO 8601 time written without an offset
NUMBERS = frozenset({"total_s", *STEP_FIELDS})
NEEDED = tuple(name for name in REQUIRED if name != "source")
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
MAX_ERRORS_SHOWN = 10


def export_csv(trials: Iterable[Trial]) -> str:
    """The trials as CSV text, header first, oldest first as given."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS)
    for trial in trials:
        row = asdict(trial) | {"total_s": trial.total_s}
        writer.writerow(_cell(row[name]) for name in COLUMNS)
    return out.getvalue()


def parse_csv(text: str) -> list[Trial]:
    """Validated trials (source "import", no id) from CSV text; a `TrialError` naming the
    row and field of every problem (rows counted as a spreadsheet does: header = row 1)."""
    return [trial for _, trial in _parse(text)]


def import_csv(store: TrialStore, text: str) -> list[Trial]:
    """Parse, validate and store every row, or none of them; the stored trials."""
    rows = _parse(text)
    return store.insert_many([t for _, t in rows], labels=[f"row {n}" for n, _ in rows])


def _parse(text: str) -> list[tuple[int, Trial]]:
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None or not any(cell.strip() for cell in header):
        raise TrialError("the CSV file is empty: it needs a header row of " + ", ".join(NEEDED))
    names = [cell.strip() for cell in header]
    problems = [name for name in names if name not in COLUMNS]
    if problems:
        raise TrialError(
            f"row 1: unknown column {problems[0]!r}; the columns are {', '.join(COLUMNS)}",
            problems[0],
        )
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise TrialError(f"row 1: column {twice[0]!r} appears more than once", twice[0])
    missing = [name for name in NEEDED if name not in names]
    if missing:
        raise TrialError(f"row 1: column {missing[0]!r} is missing", missing[0])
    rows = [(n, cells) for n, cells in enumerate(reader, start=2) if any(c.strip() for c in cells)]
    unit = _last_digit_unit(names, [cells for _, cells in rows])
    trials, errors = [], []
    for number, cells in rows:  # blank lines, typically the last, left out
        try:
            trials.append((number, _row(number, names, cells, unit)))
        except TrialError as exc:
            errors.append(exc)
    if errors:
        shown = "; ".join(str(e) for e in errors[:MAX_ERRORS_SHOWN])
        more = len(errors) - MAX_ERRORS_SHOWN
        raise TrialError(shown + (f"; and {more} more" if more > 0 else ""), errors[0].field)
    return trials


def _row(number: int, names: list[str], cells: list[str], unit: float) -> Trial:
    where = f"row {number}"
    if len(cells) != len(names):
        raise TrialError(f"{where}: {len(cells)} cells, the header has {len(names)}")
    texts = {name: cell.strip() for name, cell in zip(names, cells, strict=True)}
    record, offsets = {}, {}
    for name, text in texts.items():
        if name in TIMES:
            record[name], offsets[name] = _time(where, name, text)
        else:
            record[name] = _value(where, name, text)
    _take_offset(where, record, offsets)
    if record.get("source") is None:
        record["source"] = "import"
    total = record.pop("total_s", None)
    trial = validate_trial(record, where)  # a source and id the file gives are checked too
    if total is not None and trial.total_s is not None:
        # Each of the cells summed, and the total, may be half a unit off what was summed.
        rounding = 0.5 * unit * (1 + len(STEP_FIELDS)) + 8 * math.ulp(max(1.0, total))
        check_total(trial, total, where, rounding)
    elif total is not None:
        check_total(trial, total, where)
    return replace(trial, source="import", id=None)


def _take_offset(where: str, record: dict[str, Any], offsets: dict[str, str | None]) -> None:
    """The zoned times' offset into `utc_offset`: one offset per trial, agreeing with the
    file's own utc_offset column where it has one."""
    given = record.get("utc_offset")
    for name, offset in sorted(offsets.items(), key=lambda item: item[1] == NO_ZONE):
        if offset is None:
            continue
        if offset == NO_ZONE:
            if given is not None:  # read as UTC, it would be off by the offset
                raise TrialError(
                    f"{where}: field {name!r} has no offset from UTC, but the trial's times "
                    f"are at UTC{given}: write it with its offset, e.g. {_example(given)}",
                    name,
                )
            continue
        if given is not None and offset != given:
            raise TrialError(
                f"{where}: field {name!r} is at UTC{offset}, but the trial's times are at "
                f"UTC{given}: give them in one zone",
                name,
            )
        given = offset
    if given is not None:
        record["utc_offset"] = given


def _example(offset: str) -> str:
    return f"2026-12-01T10:01:00{offset}"


def _last_digit_unit(names: list[str], rows: list[list[str]]) -> float:
    """The file's precision for durations: a unit of the last digit its most precise step
    or total cell shows (0.01 for a sheet shown to two decimals; 1 for whole seconds)."""
    summed = [i for i, name in enumerate(names) if name in NUMBERS]
    exponents = [0]
    for cells in rows:
        for i in summed:
            try:
                exponent = Decimal(cells[i].strip()).as_tuple().exponent
            except (IndexError, InvalidOperation):
                continue  # a short row or a bad cell: refused on its own
            if isinstance(exponent, int):
                exponents.append(exponent)
    return 10.0 ** min(exponents)


def _value(where: str, name: str, text: str) -> Any:
    if not text:
        return None
    if name in INTEGERS:
        try:
            return int(text)
        except ValueError:
            raise TrialError(
                f"{where}: field {name!r} must be an integer, got {text!r}", name
            ) from None
    if name in NUMBERS:
        try:
            return float(text)
        except ValueError:
            raise TrialError(
                f"{where}: field {name!r} must be a number of seconds, got {text!r}", name
            ) from None

    if text.startswith("'") and text[1:].startswith(FORMULA_START):
        return text[1:]
    return text


def _time(where: str, name: str, text: str) -> tuple[float | None, str | None]:
    """Epoch seconds and the offset from UTC it was written with (None: epoch seconds,
    `NO_ZONE`: an ISO time without one, read as UTC)."""
    if not text:
        return None, None
    try:
        return float(text), None
    except ValueError:
        pass
    try:
        moment = datetime.fromisoformat(text)
    except ValueError:
        raise TrialError(
            f"{where}: field {name!r} must be epoch seconds or an ISO 8601 time such as "
            f"2026-12-01T10:01:00+00:00, got {text!r}",
            name,
        ) from None
    if moment.tzinfo is None:
        return moment.replace(tzinfo=UTC).timestamp(), NO_ZONE
    return moment.timestamp(), _offset_text(moment)


def _offset_text(moment: datetime) -> str:
    minutes = round(moment.utcoffset().total_seconds() / 60)  # type: ignore[union-attr]
    sign = "-" if minutes < 0 else "+"
    return f"{sign}{abs(minutes) // 60:02d}:{abs(minutes) % 60:02d}"


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    return "'" + text if isinstance(value, str) and text.startswith(FORMULA_START) else text
