"""The credential of the loopback bus server: without it, no client joins the bus.

Anyone who can join the rig's CAN bus can enable the controller and move the arm, so the
`uw3hil bus` server admits a client only when the path of its WebSocket URL is the
token (``ws://127.0.0.1:54701/<token>``). Clients take the token from the environment
(`TOKEN_ENV`, or a file named by `TOKEN_FILE_ENV`, a container's mounted secret), else
from the token file, which the first server or rig of a user creates (mode 0600, in a
directory of mode 0700): the programs of one user find it, other users cannot read it.
The token never goes on a command line, where `ps` would show it.

A ship deployment has no bus server at all: the backend talks SocketCAN on the
controller's own interface (docs/security.md).
"""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

TOKEN_ENV = "UW3HIL_BUS_TOKEN"
TOKEN_FILE_ENV = "UW3HIL_BUS_TOKEN_FILE"  # a mounted secret (containers)
TOKEN_BYTES = 24
MIN_TOKEN_CHARS = 16


def token_file() -> Path:
    """Where the token of this user's rig lives: the runtime directory if the session
    has one (a tmpfs, gone at logout), else the state directory."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    base = (
        Path(runtime)
        if runtime
        else Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    )
    return base / "uw3hil" / "bus-token"


def read_token(path: Path | None = None) -> str | None:
    """The token of the file ``path``; without one, of the environment, else of the
    default token file. None if there is none."""
    if path is None:
        given = os.environ.get(TOKEN_ENV, "").strip()
        if given:
            return _checked(given, f"${TOKEN_ENV}")
        named = os.environ.get(TOKEN_FILE_ENV, "").strip()
        if named and not Path(named).is_file():
            raise ValueError(f"${TOKEN_FILE_ENV} names {named}, which is not a file")
        path = Path(named) if named else token_file()
    try:
        text = path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        return None
    return _checked(text, str(path)) if text else None


def ensure_token(path: Path | None = None) -> str:
    """The token there is (`read_token`), or a new one written to the token file."""
    found = read_token(path)
    if found is not None:
        return found
    path = path or token_file()
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    token = secrets.token_urlsafe(TOKEN_BYTES)
    try:
        # O_EXCL: of two rigs starting at once, one writes and the other reads its token.
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        again = read_token(path)
        if again is None:
            raise ValueError(f"bus token file {path} is empty") from None
        return again
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.write(token + "\n")
    return token


def with_token(channel: str, token: str | None) -> str:
    """The channel URL a client connects to: the token as its path, unless it has one."""
    parts = urlsplit(channel if "://" in channel else f"ws://{channel}")
    if token is None or parts.path.strip("/"):
        return channel
    return urlunsplit((parts.scheme, parts.netloc, "/" + token, "", ""))


def admits(path: str, token: str) -> bool:
    """Whether a request path carries ``token`` (compared in constant time)."""
    return hmac.compare_digest(path.strip("/").encode(), token.encode())


def _checked(token: str, source: str) -> str:
    if len(token) < MIN_TOKEN_CHARS or not token.replace("-", "").replace("_", "").isalnum():
        raise ValueError(
            f"the bus token of {source} must be at least {MIN_TOKEN_CHARS} characters of"
            " letters, digits, '-' and '_'"
        )
    return token
