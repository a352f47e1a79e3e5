"""Trials as CSV: export for a spreadsheet or a statistics package, import of runs timed
elsewhere (a stopwatch, another rig, the paper's own sets).

One row per trial, a header row first. Times are written with Python's shortest exact
float repr, so export -> import gives back the same numbers. An exported file imports
as it is: `id` and `source` are checked and then replaced (new ids, source "import"), and
`total_s` must equal the sum of the steps.

Text cells that a spreadsheet would run as a formula (=, +, -, @ first) are written with
a leading apostrophe, and the import removes it: an operator name typed on the page must
not become a formula on the analyst's machine.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from dataclasses import asdict, replace
from typing import Any

from .store import FIELDS, REQUIRED, STEP_FIELDS, Trial, TrialError, TrialStore, validate_trial

COLUMNS = (*FIELDS[:9], "total_s", *FIELDS[9:])
INTEGERS = frozenset({"id", "set_index"})
NUMBERS = frozenset({"started_at", "ended_at", "total_s", *STEP_FIELDS})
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
    trials, errors = [], []
    for number, cells in enumerate(reader, start=2):
        if not any(cell.strip() for cell in cells):
            continue  # a blank line, typically the last
        try:
            trials.append((number, _row(number, names, cells)))
        except TrialError as exc:
            errors.append(exc)
    if errors:
        shown = "; ".join(str(e) for e in errors[:MAX_ERRORS_SHOWN])
        more = len(errors) - MAX_ERRORS_SHOWN
        raise TrialError(shown + (f"; and {more} more" if more > 0 else ""), errors[0].field)
    return trials


def _row(number: int, names: list[str], cells: list[str]) -> Trial:
    where = f"row {number}"
    if len(cells) != len(names):
        raise TrialError(f"{where}: {len(cells)} cells, the header has {len(names)}")
    record = {name: _value(where, name, cell) for name, cell in zip(names, cells, strict=True)}
    if record.get("source") is None:
        record["source"] = "import"
    trial = validate_trial(record, where)  # a source and id the file gives are checked too
    return replace(trial, source="import", id=None)


def _value(where: str, name: str, cell: str) -> Any:
    text = cell.strip()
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


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    return "'" + text if isinstance(value, str) and text.startswith(FORMULA_START) else text
