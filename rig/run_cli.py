"""`uw3hil run SCENARIO`: a scripted operator does the cable gripping task on the rig.

Starts a fresh rig (bus server, emulator and backend as separate processes on the remote bus,
on free ports) unless `--api`, `--harness` and `--token` name an existing one, runs the
scenario through the operator API, prints the JSON report on stdout (and to `--report
FILE`), and shows progress on stderr (scenarios/README.md has the format and the report).
Exit code: 0 when the outcome is the scenario's `expect`, 1 when not, 2 for a bad scenario.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path

from protocol.cli_args import add_config_argument

from .scenario import ScenarioError, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario file (TOML; see scenarios/README.md)")
    parser.add_argument("--report", metavar="FILE", help="also write the JSON report here")
    parser.add_argument(
        "--api", metavar="URL", help="an existing rig's API (with --harness, --token)"
    )
    parser.add_argument("--harness", metavar="URL", help="that rig's emulator test harness")
    parser.add_argument("--token", metavar="T", help="an operator or system token of that rig")
    parser.add_argument(
        "--keep-rig", action="store_true", help="leave the fresh rig running afterwards"
    )
    add_config_argument(parser)


def progress_printer() -> Callable[[str], None]:
    """One line per step on stderr, with the seconds since the run began."""
    started = time.monotonic()

    def progress(text: str) -> None:
        elapsed = time.monotonic() - started
        print(f"uw3hil run: [{elapsed:6.1f} s] {text}", file=sys.stderr, flush=True)

    return progress


def run(args: argparse.Namespace) -> int:
    existing = [args.api, args.harness, args.token]
    if any(existing) and not all(existing):
        print("uw3hil run: error: --api, --harness and --token go together", file=sys.stderr)
        return 2
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request otherwise
    try:
        scenario = load_scenario(args.scenario, args.config)  # refused before the heavy imports
        from .scenario.run import Rig, run_scenario

        rig = Rig(args.api, args.harness, args.token) if all(existing) else None
        progress = progress_printer()
        progress(f"scenario {scenario.name!r}: {scenario.mode}, expecting {scenario.expect}")
        report = run_scenario(scenario, progress, rig, args.config, keep_rig=args.keep_rig)
    except ScenarioError as exc:
        print(f"uw3hil run: error: {exc}", file=sys.stderr)
        return 2
    report["file"] = str(args.scenario)
    text = json.dumps(report, indent=2)
    if args.report:
        Path(args.report).write_text(text + "\n", encoding="utf-8")
    print(text, flush=True)
    steps = report.get("steps_s") or {}
    summary = ", ".join(f"{k} {v:.1f} s" for k, v in steps.items())
    progress(
        f"{report['result']} ({'pass' if report['passed'] else 'FAIL'})"
        + (f": {summary}, total {report['total_s']:.1f} s" if steps else f": {report['reason']}")
    )
    return 0 if report["passed"] else 1
