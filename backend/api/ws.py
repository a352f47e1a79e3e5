"""The page's WebSocket: state pushed at a fixed rate, camera frames relayed untouched,
and the commands that must be fast (teleop, stop, e-stop).

Each client has one slot per kind of news (state, each camera) that newer news
overwrites, and a sender task that sends whatever is in the slots when it is free: a slow
client gets fewer frames, never a queue, and never slows the others down. A frame older
than ``[backend.streams] max_frame_age_s`` when its turn comes is dropped, not sent.

A client that acknowledges frames (``{"type": "video", "ack": true}``, then a
``frame_ack`` per frame, as the page does) has at most one frame per camera in flight:
the next one, the newest, is sent once the last is acknowledged, so no buffer between
here and its screen can fill with old frames. Others get each frame once the previous
send has been taken by the transport. The frames' side of a client: `video.VideoOut`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections import deque
from typing import Any

from fastapi import WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from ..control.supervisor import Activity
from ..errors import BackendError
from ..vision.stream import StreamFrame
from . import video
from .budget import MessageBudget
from .errors import describe_validation, error_kind
from .models import TeleopIn
from .security import Principal, origin_allowed, own_origins, websocket_credentials
from .station import AUDITED_BEFORE_ACK, COMMANDS, Station
from .video import VideoOut, parse_frame_ack, video_options

log = logging.getLogger("uw3hil.backend.ws")

MAX_REPLIES = 32  # acks and errors a client has not yet taken; older ones are dropped
COMMAND_TYPES = ("teleop", "stop", "estop", "video", "frame_ack", "ping")


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number this API accepts")


def _stop_of(text: str) -> dict | None:
    """The bare stop or e-stop ``text`` asks for (its type and id, nothing else), if it
    is one: a stop acts whatever else the message carries or however large it is."""
    with contextlib.suppress(ValueError, RecursionError):
        data = json.loads(text)
        if isinstance(data, dict) and data.get("type") in ("stop", "estop"):
            ident = data.get("id")
            return {"type": data["type"], "id": ident if isinstance(ident, int | str) else None}
    return None


def _is_stop(text: str) -> bool:
    return _stop_of(text) is not None


class Client:
    def __init__(
        self, websocket: WebSocket, principal: Principal, rate: float, max_frame_age_s: float
    ) -> None:
        self.websocket, self.principal = websocket, principal
        self.budget = MessageBudget(rate)
        self.video = VideoOut(max_frame_age_s)
        self.state: str | None = None
        self.replies: deque[str] = deque(maxlen=MAX_REPLIES)
        self.wake = asyncio.Event()

    def reply(self, message: dict) -> None:
        self.replies.append(json.dumps(message))
        self.wake.set()

    def acknowledge(self, camera: str, sequence: int) -> bool:
        """A frame_ack; True (and the sender woken) when it was of the frame in flight."""
        if not self.video.acknowledge(camera, sequence):
            return False
        self.wake.set()
        return True

    async def send_forever(self) -> None:
        while True:
            await self._wait()
            while self.replies:
                await self.websocket.send_text(self.replies.popleft())
            state, self.state = self.state, None
            if state is not None:
                await self.websocket.send_text(state)
            await self.video.send(self.websocket.send_bytes)

    async def _wait(self) -> None:
        """Until woken, or until the oldest unacknowledged frame times out."""
        limit = self.video.wait_limit()
        if limit is None:
            await self.wake.wait()
        else:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.wake.wait(), limit)
        self.wake.clear()


class Hub:
    """Every connected page, and the tasks that feed them."""

    def __init__(self, station: Station) -> None:
        self.station = station
        config = station.config
        self.origins = own_origins(config.host, config.port) + list(config.allowed_origins)
        self.clients: set[Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self.state_messages = 0

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        for stream in self.station.backend.streams.values():
            stream.listeners.append(self._on_frame)
        self._task = asyncio.create_task(self._push_state())

    async def stop(self) -> None:
        for stream in self.station.backend.streams.values():
            with contextlib.suppress(ValueError):
                stream.listeners.remove(self._on_frame)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    def _on_frame(self, frame: StreamFrame) -> None:
        """On the camera's reader thread: hand over to the event loop, nothing more."""
        if self._loop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._publish_frame, frame)

    def _publish_frame(self, frame: StreamFrame) -> None:
        for client in self.clients:
            if client.video.offer(frame):
                client.wake.set()  # else the ack wakes it, and this frame waits

    async def _push_state(self) -> None:
        period = 1.0 / self.station.config.state_rate_hz
        next_at = time.monotonic()
        while True:
            try:
                self.station.control.tick()
                if self.clients:
                    text = json.dumps({"type": "state", **self.station.state()})
                    for client in self.clients:
                        client.state = text
                        client.wake.set()
                    self.state_messages += 1
            except Exception:  # a bad snapshot must not end the push for everybody
                log.exception("state push failed")
            next_at += period
            await asyncio.sleep(max(0.0, next_at - time.monotonic()))
            next_at = max(next_at, time.monotonic() - period)

    # -- one connection -------------------------------------------------------------------------
    async def serve(self, websocket: WebSocket) -> None:
        station = self.station
        headers = websocket.headers
        if not origin_allowed(headers.get("origin"), self.origins):
            detail = (
                f"origin {headers.get('origin')!r} is not allowed; allowed:"
                f" {', '.join(self.origins) or 'none'} ([backend.api] allowed_origins)"
            )
            await _deny(websocket, 403, "forbidden", detail)
            return
        token, subprotocol = websocket_credentials(
            headers.get("authorization"), websocket.scope.get("subprotocols", [])
        )
        try:
            principal = station.authenticate(token)
        except BackendError as exc:
            station.audit.record_unauthenticated("ws", "connect", str(exc))
            await _deny(websocket, 401, "unauthorized", str(exc))
            return
        crowded = self._crowded(principal)
        if crowded is not None:
            station.audit.record(principal, "ws", "connect", None, "refused", crowded)
            await _deny(websocket, 429, "too_many_connections", crowded)
            return
        await websocket.accept(subprotocol=subprotocol)
        max_age_s = station.backend.config.streams.max_frame_age_s
        client = Client(websocket, principal, station.config.ws_max_messages_per_s, max_age_s)
        hello = {
            "type": "hello",
            "principal": {"name": principal.name, "role": principal.role.value},
            "cameras": station.cameras_out(),
            "limits": {
                "ws_max_message_bytes": station.config.ws_max_message_bytes,
                "ws_max_messages_per_s": station.config.ws_max_messages_per_s,
                "video_max_frame_age_s": max_age_s,
                "video_ack_timeout_s": video.ACK_TIMEOUT_S,
            },
        }
        await websocket.send_text(json.dumps(hello))
        self.clients.add(client)
        sender = asyncio.create_task(client.send_forever())
        try:
            await self._receive(client)
        except WebSocketDisconnect:
            pass
        finally:
            self.clients.discard(client)
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender
            self._left(client)

    def _crowded(self, who: Principal) -> str | None:
        """Why one more connection is refused, if it is: each token and the station have a
        cap, so that no client can use up the sockets, tasks and video of everyone."""
        config = self.station.config
        if len(self.clients) >= config.ws_max_connections:
            return f"the station has its {config.ws_max_connections} WebSocket connections"
        mine = sum(1 for c in self.clients if c.principal == who)
        if mine >= config.ws_max_connections_per_token:
            return (
                f"{who.name} has {mine} WebSocket connections, the most one token may have"
                " ([backend.api] ws_max_connections_per_token)"
            )
        return None

    def _left(self, client: Client) -> None:
        """The controlling operator's last page closed during a motion: stop, not carry on
        unwatched. (Teleop stops by its deadman anyway.)"""
        who = client.principal
        still_there = any(c.principal == who for c in self.clients)
        backend = self.station.backend
        if (
            not still_there
            and self.station.control.holder == who
            and backend.activity == Activity.ASSIST
        ):
            backend.stop(f"{who.name}'s page disconnected during the motion")

    async def _receive(self, client: Client) -> None:
        limit = self.station.config.ws_max_message_bytes
        while True:
            message = await client.websocket.receive()
            if message["type"] == "websocket.disconnect":
                raise WebSocketDisconnect(message.get("code", 1000))
            text = message.get("text")
            if text is not None and self._frame_acked(client, text):
                continue  # at most one per frame sent: outside the message budget
            if not client.budget.take():
                if client.budget.exhausted:
                    await self._close_flooder(client)
                    return
                if text is None or not _is_stop(text):  # stopping is never rate-limited
                    self._drop(client)
                    continue
            if text is None:
                client.reply(_error(None, "invalid", "binary messages are not accepted: send JSON"))
                continue
            if len(text.encode()) > limit:
                if (stop := _stop_of(text)) is not None:
                    self._handle(client, json.dumps(stop))
                    continue
                client.reply(
                    _error(
                        None,
                        "too_large",
                        f"message of {len(text.encode())} bytes; the limit is {limit}",
                    )
                )
                continue
            self._handle(client, text)

    @staticmethod
    def _frame_acked(client: Client, text: str) -> bool:
        """A frame_ack of the frame in flight: handled here, at once and for free."""
        if not client.video.acks:
            return False
        ack = parse_frame_ack(text)
        return ack is not None and client.acknowledge(*ack)

    async def _close_flooder(self, client: Client) -> None:
        rate = client.budget.rate
        log.warning("closing %s's WebSocket: over %g messages/s", client.principal.name, rate)
        # The replies still queued go first: a receive loop fed as fast as this one may not
        # have let the sender run, and the flooder is owed the error that says why.
        with contextlib.suppress(Exception):
            while client.replies:
                await client.websocket.send_text(client.replies.popleft())
        await client.websocket.close(1008, f"over {rate:g} messages/s")

    def _drop(self, client: Client) -> None:
        """A message over the budget is not handled; the first of a run says why."""
        if client.budget.over == 1:
            detail = (
                f"over {client.budget.rate:g} messages/s: messages are dropped (stop and estop"
                " still count); a second more of this closes the connection"
            )
            client.reply(_error(None, "rate_limited", detail))

    def _handle(self, client: Client, text: str) -> None:
        try:
            data = json.loads(text, parse_constant=_refuse_constant)
        except ValueError as exc:
            client.reply(_error(None, "invalid", f"not valid JSON: {exc}"))
            return
        except RecursionError:
            client.reply(_error(None, "invalid", "nested too deeply; send a flat JSON object"))
            return
        if not isinstance(data, dict) or not isinstance(data.get("type"), str):
            client.reply(_error(None, "invalid", 'send a JSON object with a "type" field'))
            return
        ident = data.get("id")
        if not (ident is None or isinstance(ident, int | str)):
            ident = None
        kind = data["type"]
        try:
            detail = self._dispatch(client, kind, data)
        except ValidationError as exc:
            detail = describe_validation(exc.errors())
            if kind in COMMANDS:  # refused before Station.execute could audit it
                self.station.audit.record(client.principal, "ws", kind, None, "refused", detail)
            client.reply(_error(ident, "invalid", detail))
        except (BackendError, ValueError) as exc:
            client.reply(_error(ident, error_kind(exc), str(exc)))
        else:
            if detail is None:
                return
            ack = {"type": "ack", "id": ident, "command": kind, "detail": detail}
            if kind in AUDITED_BEFORE_ACK:
                self._ack_once_audited(client, ack)
            else:
                client.reply(ack)

    def _ack_once_audited(self, client: Client, ack: dict) -> None:
        """Send ``ack`` once the command's audit row is on disk (it was the newest row)."""
        loop = asyncio.get_running_loop()
        command = ack["command"]

        def written(ok: bool) -> None:
            reply = ack
            if not ok:
                detail = f"{command} was carried out, but its audit record could not be written"
                reply = _error(ack["id"], "audit_unavailable", detail)
            loop.call_soon_threadsafe(client.reply, reply)

        self.station.audit.when_written(self.station.audit.receipt(), written)

    def _dispatch(self, client: Client, kind: str, data: dict) -> str | None:
        station, who = self.station, client.principal
        fields = {k: v for k, v in data.items() if k not in ("type", "id")}
        if kind == "teleop":
            body = TeleopIn(**fields)
            station.execute(
                who,
                "ws",
                "teleop",
                body.model_dump(),
                lambda: station.teleop(body.velocities_rad_s, body.jaw, body.tool),
                wait_for_audit=False,  # the ack waits instead: _ack_once_audited
            )
            return "commanded"
        if kind == "stop":  # as POST /stop: an escalated stop says what was done instead
            instead = station.execute(who, "ws", kind, None, lambda: station.stop(who))
            return instead or "stopped: holding"
        if kind == "estop":
            station.execute(who, "ws", kind, None, lambda: station.estop(who))
            return "e-stop sent"
        if kind == "video":
            return self._video(client, fields)
        if kind == "frame_ack":
            if parse_frame_ack(json.dumps(data)) is None:
                raise ValueError('frame_ack takes "camera" ("left" or "right") and "sequence"')
            return None  # not the frame in flight (late, or no acks asked for): ignored
        if kind == "ping":
            client.reply({"type": "pong", "t": data.get("t"), "server_time": time.time()})
            return None
        raise ValueError(f"unknown message type {kind!r}; allowed: {', '.join(COMMAND_TYPES)}")

    @staticmethod
    def _video(client: Client, fields: dict) -> str:
        client.video.configure(*video_options(fields))
        client.wake.set()
        return client.video.describe()


def _error(ident: Any, kind: str, detail: str) -> dict:
    return {"type": "error", "id": ident, "error": kind, "detail": detail}


async def _deny(websocket: WebSocket, status: int, kind: str, detail: str) -> None:
    """Refuse the handshake with an HTTP status where the server can send one."""
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(
            JSONResponse({"detail": detail, "error": kind}, status_code=status)
        )
    else:
        await websocket.close(code=1008, reason=detail[:120])
