"""`uw3hil faults`: run the fault suite and report each fault's safe reaction, measured.

Each case brings up (or reuses) a rig of separate processes on free ports, drives the
arm, injects its fault and judges the reaction from the emulator's truth; the table
goes to stdout, progress per case to stderr. Exit 0 only if every case passed.
"""

from __future__ import annotations

import argparse
import sys
import time

from .faults import CASES, run_suite, select
from .faults.report import table, write_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quick", action="store_true", help="the CI subset (a few minutes on two cores)"
    )
    parser.add_argument(
        "--only",
        nargs="+",
        default=[],
        metavar="NAME",
        help="only these cases: " + ", ".join(c.name for c in CASES),
    )
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")


def _progress(text: str) -> None:
    print(f"faults: {text}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    cases = select(args.quick, args.only)
    started = time.monotonic()
    run_suite(cases, _progress)
    _progress(f"{len(cases)} cases in {time.monotonic() - started:.0f} s")
    print(table(cases), flush=True)
    if args.json:
        write_json(cases, args.json)
    return 0 if all(c.result is not None and c.result.passed for c in cases) else 1
