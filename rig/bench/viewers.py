"""The clients a benchmark puts on the operator station: REST with a token, and viewers on
the WebSocket counting what they receive."""

from __future__ import annotations

import contextlib
import json
import threading
from collections.abc import Iterator

import httpx

from ..processes import Rig

VIEWER_CLIENTS = 4
# The load runs put twenty-odd viewers on one token, past the station's per-token cap (8):
# the caps are raised for them, the rest of the configuration is as shipped.
LOAD_SETTINGS = {
    "UW3HIL_BACKEND__API__WS_MAX_CONNECTIONS_PER_TOKEN": "64",
    "UW3HIL_BACKEND__API__WS_MAX_CONNECTIONS": "128",
}


def rest(rig: Rig, name: str, timeout: float = 10.0) -> httpx.Client:
    """An HTTP client for the rig's `/api/v1` with the bearer token of ``name``."""
    return httpx.Client(
        base_url=f"{rig.api_url}/api/v1",
        headers={"Authorization": f"Bearer {rig.tokens[name].token}"},
        timeout=timeout,
    )


class Viewer(threading.Thread):
    """One WebSocket client with a viewer's token, counting what it receives; with
    ``pace_s``, a slow one that takes a message only every ``pace_s`` seconds."""

    def __init__(self, url: str, token: str, pace_s: float = 0.0) -> None:
        super().__init__(daemon=True)
        self.url, self.token, self.pace_s = url, token, pace_s
        self.states = 0
        self.frames = 0
        self.connected = threading.Event()
        self.error: BaseException | None = None
        self._closing = threading.Event()

    def run(self) -> None:
        from websockets.sync.client import connect

        try:
            with connect(
                self.url,
                additional_headers={"Authorization": f"Bearer {self.token}"},
                subprotocols=["uw3hil.v1"],
                max_size=None,
            ) as ws:
                ws.send('{"type": "video", "enabled": true}')
                self.connected.set()
                while not self._closing.wait(self.pace_s):
                    try:
                        message = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    if isinstance(message, bytes):
                        self.frames += 1
                    elif json.loads(message).get("type") == "state":
                        self.states += 1
        except BaseException as exc:  # reported by the bench, never raised in the thread
            self.error = exc
            self.connected.set()

    def close(self) -> None:
        self._closing.set()
        self.join(timeout=3.0)


@contextlib.contextmanager
def viewers(rig: Rig, name: str, count: int = VIEWER_CLIENTS) -> Iterator[list[Viewer]]:
    clients = [Viewer(rig.ws_url(), rig.tokens[name].token) for _ in range(count)]
    for client in clients:
        client.start()
    try:
        for client in clients:
            client.connected.wait(10.0)
            if client.error is not None or not client.connected.is_set():
                raise RuntimeError(f"a viewer could not connect: {client.error!r}")
        yield clients
    finally:
        for client in clients:
            client.close()
