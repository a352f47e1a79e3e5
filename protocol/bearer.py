"""Bearer credentials over HTTP, for every server and client of the rig: reading one from
a request's ``Authorization`` header, checking it in constant time, and sending this
user's bus token (protocol/bus_token.py) to the emulator's camera streams and harness."""

from __future__ import annotations

import hmac

from . import bus_token


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header value, else None."""
    if authorization is None:
        return None
    parts = authorization.split()
    if len(parts) != 2 or parts[0].lower() != "bearer":
        return None
    return parts[1]


def bearer_matches(authorization: str | None, secret: str) -> bool:
    """Whether the header carries ``secret`` (compared in constant time)."""
    given = bearer_token(authorization) or ""
    return hmac.compare_digest(given.encode(), secret.encode())


def bus_authorization() -> dict[str, str]:
    """The header a rig client sends to the emulator's streams and harness: this user's
    bus token; none where there is no token."""
    token = bus_token.read_token()
    return {"Authorization": f"Bearer {token}"} if token else {}
