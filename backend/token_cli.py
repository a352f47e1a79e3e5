"""`uw3hil token new`: a fresh API token, and the entry for the tokens file.

The secret is printed once, for its holder; the tokens file only ever gets its SHA-256.
After adding the entry, ``kill -HUP`` the station process (or restart the backend): it
reloads the tokens file without dropping anyone else. Revoking a token is deleting its
entry and the same signal.
"""

from __future__ import annotations

import argparse
import secrets
import sys
from datetime import datetime

from backend.config import ApiToken

TOKEN_BYTES = 24


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="token_command", required=True, metavar="COMMAND")
    p = sub.add_parser("new", help="a new secret, and its [[tokens]] entry (hashed)")
    p.add_argument("--name", required=True, help="who holds it, as the audit log names them")
    p.add_argument("--role", required=True, choices=("viewer", "operator", "system"))
    p.add_argument(
        "--expires",
        type=datetime.fromisoformat,
        help="refused from then on, ISO 8601 with an offset (2027-01-31T00:00:00+00:00)",
    )


def run(args: argparse.Namespace) -> int:
    secret = secrets.token_urlsafe(TOKEN_BYTES)
    entry = ApiToken(name=args.name, role=args.role, token=secret, expires=args.expires)
    print(f"# {entry.name}'s secret, shown only now: give it to them, keep it nowhere else")
    print(secret)
    print("# add to the tokens file ([backend.api] tokens_file), then kill -HUP the station")
    print("[[tokens]]")
    print(f'name = "{entry.name}"')
    print(f'role = "{entry.role}"')
    print(f'token_sha256 = "{entry.digest()}"')
    if entry.expires is not None:
        print(f"expires = {entry.expires.isoformat()}")
    sys.stdout.flush()
    return 0
