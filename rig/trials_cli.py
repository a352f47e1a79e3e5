"""`uw3hil trials`: the trial records of the cable gripping task (docs/trials.md).

- ``report``: Table 3 of the paper as text (or ``--json``), optionally Figure 12's box plots
  as SVG/PNG and every trial as CSV;
- ``import FILE.csv``: add trials timed elsewhere, all rows or none;
- ``list``: the trials, oldest first.

The database is `[backend.trials] db` of the rig configuration unless ``--db`` names one.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import UTC, datetime
from pathlib import Path

from backend.config import BackendConfig
from backend.trials import STATUSES, Trial, TrialStore, format_table3, table3
from backend.trials.csvio import export_csv, import_csv
from protocol.cli_args import add_config_argument
from protocol.config import load_section


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="trials_command", required=True, metavar="COMMAND")
    p = sub.add_parser(
        "report",
        help="Table 3: mean step times by mode, reduction, paired t-test; box plots, CSV",
        description="Mean step times by mode over the (operator, set) pairs complete in both "
        "modes, the reduction in %% and a paired t-test (scipy), like the paper's Table 3.",
    )
    _common(p)
    p.add_argument("--svg", metavar="FILE", help="write Figure 12 (box plots) as SVG")
    p.add_argument("--png", metavar="FILE", help="write Figure 12 (box plots) as PNG")
    p.add_argument("--csv", metavar="FILE", help="write every trial as CSV")
    p.add_argument("--json", action="store_true", help="print the table as JSON instead")
    p = sub.add_parser("import", help="add trials from a CSV file (all rows or none)")
    p.add_argument("file", help="CSV with a header row (docs/trials.md has the columns)")
    _common(p)
    p = sub.add_parser("list", help="the trials, oldest first")
    _common(p)
    p.add_argument("--status", choices=STATUSES, help="only trials of this status")
    p.add_argument("--json", action="store_true", help="as JSON")


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", metavar="PATH", help="trials database (default [backend.trials])")
    add_config_argument(parser)


def run(args: argparse.Namespace) -> int:
    return {"report": _report, "import": _import, "list": _list}[args.trials_command](args)


def open_store(args: argparse.Namespace, create: bool = False) -> TrialStore:
    """The store of ``--db`` or the configuration; reading never creates an empty one."""
    path = Path(args.db or load_section("backend", BackendConfig, args.config).trials.db)
    if not create and not path.is_file():
        raise FileNotFoundError(
            f"no trials database at {path}: record trials on the station, or "
            "`uw3hil trials import FILE.csv` first"
        )
    return TrialStore(path)


def _report(args: argparse.Namespace) -> int:
    store = open_store(args)
    try:
        trials = store.list()
    finally:
        store.close()
    table = table3(trials)
    if args.json:
        print(json.dumps(table.to_dict(), indent=2))
    else:
        print(format_table3(table))
    if args.svg or args.png:
        from backend.trials import plots  # matplotlib only when a figure is asked for

        if args.svg:
            _write(args.svg, plots.boxplot_svg(trials))
        if args.png:
            _write(args.png, plots.boxplot_png(trials))
    if args.csv:
        _write(args.csv, export_csv(trials).encode("utf-8"))
    return 0


def _import(args: argparse.Namespace) -> int:
    path = Path(args.file)
    text = path.read_text(encoding="utf-8-sig")  # a spreadsheet's BOM is not a column name
    store = open_store(args, create=True)
    try:
        stored = import_csv(store, text)
    finally:
        store.close()
    print(f"imported {len(stored)} trial(s) from {path} into {store.path}")
    return 0


def _list(args: argparse.Namespace) -> int:
    store = open_store(args)
    try:
        trials = store.list(status=args.status)
    finally:
        store.close()
    if args.json:
        print(json.dumps([t.as_dict() for t in trials], indent=2))
        return 0
    print(
        f"{'id':>4}  {'operator':<12} {'set':>3}  {'mode':<12} {'source':<6}  {'status':<8} "
        f"{'started (UTC)':<19} {'approach':>8} {'seize':>7} {'displace':>8} {'total':>8}  notes"
    )
    for trial in trials:
        print(_line(trial))
    print(f"{len(trials)} trial(s)", file=sys.stderr)
    return 0


def _line(trial: Trial) -> str:
    started = datetime.fromtimestamp(trial.started_at, UTC).strftime("%Y-%m-%d %H:%M:%S")
    steps = [_s(trial.approaching_s, 8), _s(trial.seizing_s, 7), _s(trial.displacing_s, 8)]
    return (
        f"{trial.id:>4}  {trial.operator[:12]:<12} {trial.set_index:>3}  {trial.mode:<12} "
        f"{trial.source:<6}  {trial.status:<8} {started:<19} {' '.join(steps)} "
        f"{_s(trial.total_s, 8)}  {trial.notes}"
    )


def _s(value: float | None, width: int) -> str:
    return f"{'-' if value is None else f'{value:.2f}':>{width}}"


def _write(path: str, data: bytes) -> None:
    Path(path).write_bytes(data)
    print(f"wrote {path} ({len(data)} bytes)", file=sys.stderr)
