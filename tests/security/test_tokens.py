"""Finding 8: tokens are kept as hashes, may expire, and are reloaded without a restart."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from pydantic import ValidationError

from backend.api.security import TokenStore
from backend.config import ApiConfig, ApiToken

NOW = datetime(2027, 1, 1, tzinfo=UTC)


def new_token(*args: str) -> tuple[str, str]:
    """`uw3hil token new`: (the secret, the tokens-file entry)."""
    out = subprocess.run(
        [sys.executable, "-m", "rig", "token", "new", *args],
        capture_output=True, text=True, check=True, timeout=60.0,
    ).stdout  # fmt: skip
    lines = out.splitlines()
    return lines[1], "\n".join(line for line in lines[2:] if not line.startswith("#"))


def test_a_tokens_file_holds_only_the_hash_and_it_authenticates(tmp_path: Path) -> None:
    secret, entry = new_token("--name", "ann", "--role", "operator")
    path = tmp_path / "tokens.toml"
    path.write_text(entry + "\n")
    assert secret not in path.read_text()
    store = TokenStore.from_config(ApiConfig(tokens_file=str(path)))
    principal = store.lookup(secret)
    assert principal is not None and (principal.name, principal.role.value) == ("ann", "operator")
    assert store.lookup(secret[:-1] + ("A" if secret[-1] != "A" else "B")) is None


def test_an_expired_token_is_refused(tmp_path: Path) -> None:
    secret, entry = new_token("--name", "ann", "--role", "viewer", "--expires", NOW.isoformat())
    tokens = [ApiToken(**t) for t in tomllib.loads(entry)["tokens"]]
    before = TokenStore(tokens, clock=lambda: NOW - timedelta(seconds=1))
    after = TokenStore(tokens, clock=lambda: NOW)
    assert before.lookup(secret) is not None
    assert after.lookup(secret) is None


@pytest.mark.parametrize(
    "fields",
    [
        {},  # no secret
        {"token": "x" * 20, "token_sha256": "0" * 64},  # two secrets
        {"token_sha256": "not-hex"},
        {"token": "x" * 20, "expires": "2027-01-01T00:00:00"},  # no offset: whose midnight?
    ],
)
def test_a_token_entry_must_be_unambiguous(fields: dict) -> None:
    with pytest.raises(ValidationError):
        ApiToken(name="ann", role="operator", **fields)


def test_reloading_revokes_and_adds_without_a_restart(make_api, tmp_path: Path) -> None:
    first, first_entry = new_token("--name", "ann", "--role", "operator")
    second, second_entry = new_token("--name", "bob", "--role", "operator")
    path = tmp_path / "tokens.toml"
    path.write_text(first_entry + "\n")
    api = make_api(tokens_file=str(path))
    assert api.get("/state", first).status_code == 200
    path.write_text(second_entry + "\n")  # ann revoked, bob added
    api.station.reload_tokens()
    assert api.get("/state", first).status_code == 401
    assert api.get("/state", second).status_code == 200
    path.write_text("not toml [")  # a broken file keeps the tokens as they were
    api.station.reload_tokens()
    assert api.get("/state", second).status_code == 200
