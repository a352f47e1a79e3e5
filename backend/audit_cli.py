"""`uw3hil audit`: the audit log of the operator station (docs/security.md).

- ``verify``: check the hash chain; name every edited or deleted row, print the head
  (the newest row's id and hash) to keep somewhere the rig cannot write. Exit status 1
  when the chain is broken.
- ``prune --days N``: retention, delete rows older than N days (the chain stays checkable).

The database is `[backend.api] audit_db` of the rig configuration unless ``--db`` names one.
"""

from __future__ import annotations

import argparse
import json
import sqlite3
from pathlib import Path

from backend.api import audit_chain
from backend.api.audit import AuditLog
from backend.api.server import DAY_S
from backend.config import BackendConfig
from protocol.cli_args import add_config_argument
from protocol.config import load_section


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="audit_command", required=True, metavar="COMMAND")
    p = sub.add_parser("verify", help="check the hash chain: which rows were edited or deleted")
    _common(p)
    p.add_argument("--json", action="store_true", help="print the verdict as JSON")
    p = sub.add_parser("prune", help="retention: delete rows older than --days")
    _common(p)
    p.add_argument("--days", type=float, required=True, help="keep this many days of rows")


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", metavar="PATH", help="audit database (default [backend.api])")
    add_config_argument(parser)


def run(args: argparse.Namespace) -> int:
    path = Path(args.db or load_section("backend", BackendConfig, args.config).api.audit_db)
    if not path.is_file():
        raise FileNotFoundError(f"no audit log at {path}")
    if args.audit_command == "prune":
        if args.days <= 0:
            raise ValueError(f"--days must be > 0, got {args.days:g}")
        log = AuditLog(path)
        try:
            print(f"{log.prune(args.days * DAY_S)} rows older than {args.days:g} days deleted")
        finally:
            log.close()
        return 0
    # Read-only: verifying must not change the file it judges.
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
            verdict = audit_chain.verify(db)
    except sqlite3.Error as exc:
        raise ValueError(f"audit log {path} cannot be read: {exc}") from None
    if args.json:
        print(
            json.dumps(
                {
                    "intact": verdict.intact,
                    "checked": verdict.checked,
                    "unchained": verdict.unchained,
                    "problems": [{"row": r, "problem": p} for r, p in verdict.problems],
                    "head": {"id": verdict.head[0], "hash": verdict.head[1]},
                }
            )
        )
    else:
        for _, problem in verdict.problems:
            print(f"BROKEN: {problem}")
        state = "intact" if verdict.intact else f"broken ({len(verdict.problems)} problems)"
        print(f"{path}: chain {state}; {verdict.checked} rows checked", end="")
        print(f", {verdict.unchained} older rows without a hash" if verdict.unchained else "")
        print(f"head: row {verdict.head[0]} {verdict.head[1]}")
    return 0 if verdict.intact else 1
