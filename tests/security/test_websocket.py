"""Findings 10-12: the WebSocket survives hostile messages, caps its connections, and
trusts only the origins it is told (DNS rebinding is tested in tests/backend/api)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable

from tests.backend.api.conftest import Api
from tests.backend.api.test_ws import open_ws, refusal

# Within the message size limit (4096 bytes), deeper than Python's recursion limit.
NESTED = "[" * 2000 + "]" * 2000


def test_a_deeply_nested_message_is_refused_and_the_connection_stays(api: Api) -> None:
    with open_ws(api, "viewer") as (ws, _):
        ws.send(NESTED)
        error = ws.wait_type("error")
        assert error["error"] == "invalid" and "nested" in error["detail"], error
        assert ws.ping(1)["t"] == 1


def test_one_token_may_hold_only_so_many_connections(make_api: Callable[..., Api]) -> None:
    api = make_api(ws_max_connections_per_token=3)
    with contextlib.ExitStack() as held:
        for _ in range(3):
            held.enter_context(open_ws(api, "viewer"))
        refused = refusal(api, who="viewer")
        assert refused.status_code == 429
        assert "ws_max_connections_per_token" in refused.json()["detail"]
        # Another token still gets in: the cap is per token.
        with open_ws(api, "op") as (_, hello):
            assert hello["type"] == "hello"
    with open_ws(api, "viewer") as (_, hello):  # and the slots come back on close
        assert hello["type"] == "hello"


def test_the_station_caps_its_connections(make_api: Callable[..., Api]) -> None:
    api = make_api(ws_max_connections=2)
    with open_ws(api, "viewer"), open_ws(api, "op"):
        refused = refusal(api, who="system")
        assert refused.status_code == 429
        assert refused.json()["error"] == "too_many_connections"
