"""Who is asking, and what they may do (docs/api.md, "Who may do what").

Kept apart from the routes so that every rule about tokens, roles and origins lives in one
small module that can be tested without a server. Tokens are secrets: they are compared in
constant time and never appear in an error message or a log line.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import secrets
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from pydantic import Field, ValidationError

from protocol.bearer import bearer_token
from protocol.config import Section
from protocol.errors import ConfigError

from ..config import ApiConfig, ApiToken

SUBPROTOCOL = "uw3hil.v1"
TOKEN_SUBPROTOCOL_PREFIX = "bearer."


class Role(enum.StrEnum):
    VIEWER = "viewer"
    OPERATOR = "operator"
    SYSTEM = "system"


class Permission(enum.Enum):
    READ = "read"
    STOP = "stop"  # stop and e-stop: deliberately granted to every role
    ESTIMATE = "estimate"
    CONTROL = "control"  # take the control lock and, while holding it, command motion
    AUDIT = "audit"


ROLE_PERMISSIONS: dict[Role, frozenset[Permission]] = {
    Role.VIEWER: frozenset({Permission.READ, Permission.STOP}),
    Role.OPERATOR: frozenset(
        {Permission.READ, Permission.STOP, Permission.ESTIMATE, Permission.CONTROL}
    ),
    Role.SYSTEM: frozenset(Permission),
}


@dataclass(frozen=True)
class Principal:
    """An authenticated client: the token's name (as audited) and its role."""

    name: str
    role: Role

    def may(self, permission: Permission) -> bool:
        return permission in ROLE_PERMISSIONS[self.role]


class _TokensFile(Section):
    tokens: list[ApiToken] = Field(description="the [[tokens]] tables")


class TokenStore:
    """The known tokens, each mapped to the principal it authenticates.

    Only the secrets' SHA-256 digests are kept (a token file may hold nothing else): the
    tokens are long random strings, so a plain hash is as hard to reverse as the token is
    to guess. A candidate is hashed and compared with every digest in constant time.
    """

    def __init__(
        self, tokens: Iterable[ApiToken], clock: Callable[[], datetime] | None = None
    ) -> None:
        self._entries: list[tuple[bytes, Principal, datetime | None]] = []
        self._clock = clock or (lambda: datetime.now(UTC))
        by_digest: dict[bytes, str] = {}
        names: set[str] = set()
        for token in tokens:
            digest = bytes.fromhex(token.digest())
            if token.name in names:
                raise ConfigError(f"API token name {token.name!r} is used more than once")
            if digest in by_digest:
                # Name both holders, never the secret: the message may end up in a log.
                raise ConfigError(
                    f"API tokens {by_digest[digest]!r} and {token.name!r} have the same secret"
                )
            by_digest[digest] = token.name
            names.add(token.name)
            principal = Principal(token.name, Role(token.role))
            self._entries.append((digest, principal, token.expires))

    @classmethod
    def from_config(cls, api: ApiConfig) -> TokenStore:
        """The tokens of `[backend.api] tokens` plus those of `tokens_file`, if set."""
        tokens = list(api.tokens)
        if api.tokens_file is not None:
            tokens += _read_tokens_file(Path(api.tokens_file).expanduser())
        return cls(tokens)

    def lookup(self, token: str | None) -> Principal | None:
        """The principal of ``token``; None for an unknown or an expired one."""
        if not token:
            return None
        candidate = hashlib.sha256(token.encode("utf-8")).digest()
        found: Principal | None = None
        until: datetime | None = None
        # Compare against every entry, without stopping at a match, so the time taken does
        # not tell an attacker where (or whether) a token sits in the list.
        for digest, principal, expires in self._entries:
            if hmac.compare_digest(candidate, digest):
                found, until = principal, expires
        if found is not None and until is not None and self._clock() >= until:
            return None
        return found

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def names(self) -> list[str]:
        return [principal.name for _, principal, _ in self._entries]


def _read_tokens_file(path: Path) -> list[ApiToken]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"tokens file {path} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"tokens file {path} cannot be read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"tokens file {path} is not valid TOML: {exc}") from None
    try:
        return _TokensFile.model_validate(data).tokens
    except ValidationError as exc:
        # Unlike protocol.config.describe_errors, never show the input: it may be a secret.
        problems = [f"{_location(error['loc'])}: {error['msg']}" for error in exc.errors()]
        raise ConfigError(f"tokens file {path}: " + "; ".join(problems)) from None


def _location(loc: tuple[int | str, ...]) -> str:
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "(file)"


def websocket_credentials(
    authorization: str | None, subprotocols: Sequence[str]
) -> tuple[str | None, str | None]:
    """(token, subprotocol to accept) of a WebSocket handshake.

    A browser cannot set headers on a WebSocket, so it offers the token as the subprotocol
    ``bearer.<token>``. That one is never the accepted subprotocol: the server would echo
    the secret back in its response headers.
    """
    offered = [p.strip() for p in subprotocols]
    token = bearer_token(authorization)
    if token is None:
        for protocol in offered:
            candidate = protocol.removeprefix(TOKEN_SUBPROTOCOL_PREFIX)
            if candidate and candidate != protocol:
                token = candidate
                break
    return token, (SUBPROTOCOL if SUBPROTOCOL in offered else None)


def _normalised_origin(origin: str) -> str:
    return origin.strip().lower().rstrip("/")


LOOPBACK_NAMES = {"127.0.0.1": ("127.0.0.1", "localhost"), "::1": ("[::1]", "localhost")}
LOOPBACK_NAMES["localhost"] = ("localhost", "127.0.0.1")


def own_origins(host: str, port: int) -> list[str]:
    """The origins of the station's own page: the address it is bound to, by its port.

    Never derived from a request's Host header: a DNS-rebinding page sends the Host it
    likes. A station bound to every address (0.0.0.0, ::) has no own origin it can know;
    its page's origins go in ``allowed_origins``.
    """
    if host in ("0.0.0.0", "::", ""):
        return []
    names = LOOPBACK_NAMES.get(host, (f"[{host}]" if ":" in host else host,))
    return [f"{scheme}://{name}:{port}" for name in names for scheme in ("http", "https")]


def origin_allowed(origin: str | None, allowed: Sequence[str]) -> bool:
    """Whether a browser page at `origin` may open the WebSocket (against cross-site use):
    only the origins of ``allowed`` (`own_origins` and the configured ones) may.

    Browsers always send Origin on a WebSocket handshake; other clients need not, and are
    authenticated by their token alone.
    """
    if origin is None:
        return True
    seen = _normalised_origin(origin)
    if not seen or seen == "null":  # "null": sandboxed frames, file:// pages, redirects
        return False
    return seen in {_normalised_origin(a) for a in allowed}


def generate_tokens() -> list[ApiToken]:
    """Fresh random tokens for a local run (`uw3hil sim`): nothing secret is shipped."""
    roles = [("operator", "operator"), ("co-operator", "operator"), ("viewer", "viewer")]
    roles.append(("system", "system"))
    return [ApiToken(name=name, role=role, token=secrets.token_urlsafe(24)) for name, role in roles]
