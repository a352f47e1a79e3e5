"""Every HTTP request is judged before anything reads its body: length, size, type, token.

FastAPI reads and parses a route's body before the route's dependencies run, so a token
checked in a dependency comes after the cost of a body: a large unauthenticated POST once
held the event loop (and with it the stops of every page) for most of a second. This
middleware runs first and refuses, from the headers alone:

- a Content-Length that is not one non-negative integer (400);
- a body over ``max_body_bytes`` (413), announced or counted as it streams in;
- a body on an API route from a caller without a valid token (401);
- a body on an API route that is not JSON (415): a cross-site form can send text/plain
  without the browser asking first, so the type is part of the check.

Stop and e-stop are the exception: their bodies are never read, whatever their size or
type, so nothing about a body can delay or refuse a stop.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from ..errors import Unauthorized
from .security import bearer_token
from .station import Station

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
App = Callable[[Scope, Receive, Send], Awaitable[None]]

JSON_TYPES = ("application/json",)


class RequestGuard:
    """``api_prefix``: the API's routes (a token is checked for their bodies); its
    ``/stop`` and ``/estop`` never have their bodies read."""

    def __init__(self, app: App, station: Station, max_body_bytes: int, api_prefix: str) -> None:
        self.app, self.station, self.max_body_bytes = app, station, max_body_bytes
        self.api_root = api_prefix.rstrip("/") + "/"
        self.stop_routes = frozenset({f"{self.api_root}stop", f"{self.api_root}estop"})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope["path"]
        if path in self.stop_routes:
            await self.app(scope, _unread(receive), send)
            return
        refusal = self._judge(scope)
        if refusal is not None:
            await _answer(send, *refusal)
            return
        limit = self.max_body_bytes
        received = 0
        started = answered = False

        async def counted() -> Message:
            # A body streamed without a length is counted as it comes. Past the limit the
            # 413 goes out here, and the app is told the client left: FastAPI would turn
            # an exception raised while reading into an answer about the body's syntax.
            nonlocal received, answered
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    if not started and not answered:
                        answered = True
                        await _answer(send, *self._too_large())
                    return {"type": "http.disconnect"}
            return message

        async def tracked(message: Message) -> None:
            nonlocal started
            if answered:
                return  # the 413 went out instead
            started = started or message["type"] == "http.response.start"
            await send(message)

        await self.app(scope, counted, tracked)

    def _judge(self, scope: Scope) -> tuple[int, str, str, dict[str, str]] | None:
        headers = _headers(scope)
        lengths = headers.get(b"content-length", [])
        length = 0
        if lengths:
            text = lengths[0].decode("latin-1").strip()
            if len(lengths) > 1 or not text.isdigit():
                return (
                    400,
                    "invalid_length",
                    "Content-Length must be one non-negative integer",
                    {},
                )
            length = int(text)
        if length > self.max_body_bytes:
            return self._too_large()
        has_body = length > 0 or b"transfer-encoding" in headers
        if not has_body or not scope["path"].startswith(self.api_root):
            return None
        authorization = headers.get(b"authorization", [b""])[0].decode("latin-1")
        try:
            self.station.authenticate(bearer_token(authorization or None))
        except Unauthorized as exc:
            command = f"{scope['method']} {scope['path']}"
            self.station.audit.record_unauthenticated("rest", command, str(exc))
            return 401, "unauthorized", str(exc), {"WWW-Authenticate": "Bearer"}
        media = headers.get(b"content-type", [b""])[0].decode("latin-1")
        if media.split(";")[0].strip().lower() not in JSON_TYPES:
            return (
                415,
                "unsupported_media_type",
                f"a body must be JSON: send Content-Type: application/json (got {media!r})"
                if media
                else "a body must be JSON: send Content-Type: application/json",
                {},
            )
        return None

    def _too_large(self) -> tuple[int, str, str, dict[str, str]]:
        detail = f"the body is larger than {self.max_body_bytes} bytes, the API's limit"
        return 413, "too_large", detail, {"Connection": "close"}


def _headers(scope: Scope) -> dict[bytes, list[bytes]]:
    found: dict[bytes, list[bytes]] = {}
    for name, value in scope["headers"]:
        found.setdefault(name.lower(), []).append(value)
    return found


def _unread(receive: Receive) -> Receive:
    """What a stop route sees of its body: nothing. The real one is never read; after the
    empty body, only the client's disconnect is passed on."""
    given = False

    async def empty() -> Message:
        nonlocal given
        if not given:
            given = True
            return {"type": "http.request", "body": b"", "more_body": False}
        while True:
            message = await receive()
            if message["type"] != "http.request":
                return message

    return empty


async def _answer(send: Send, status: int, kind: str, detail: str, headers: dict[str, str]) -> None:
    """The API's error shape, ``{"detail": ..., "error": kind}``, written as raw ASGI."""
    body = json.dumps({"detail": detail, "error": kind}).encode()
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    raw += [(k.lower().encode(), v.encode()) for k, v in headers.items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})
