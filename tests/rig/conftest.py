"""The loopback bus relay of the rig's tests: one per test, on a free port, admitting
the clients that give its token as the URL's path."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from rig.bus_relay import BusRelay

TOKEN = "a-test-token-0123456789"


@pytest.fixture
def relay() -> Iterator[BusRelay]:
    server = BusRelay("127.0.0.1", 0, admits=lambda path: path.strip("/") == TOKEN)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    thread.join(5.0)


def url(relay: BusRelay) -> str:
    return f"ws://127.0.0.1:{relay.server_port}/{TOKEN}"
