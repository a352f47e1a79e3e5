"""The control loop's timing while the operator station is stressed, for `uw3hil bench`.

Given a running backend (`uw3hil backend`: the loop and the station as two processes),
`station_stress_figures` reads the loop's wake-up lateness as the loop itself measures
it — p99 over its own 1-s window, carried to the station in every state snapshot and
reported by ``GET /state`` as ``loop.jitter_ms_p99`` — first quiet, then while the
station serves:

- `STRESS_VIEWERS` WebSocket viewers receiving the state and both cameras;
- one slow WebSocket client that reads a message only every `SLOW_READ_S` seconds;
- a request body of `BODY_BYTES` (10 MB) posted every `BODY_PERIOD_S` seconds (the
  station refuses it; reading and refusing it is the load).

Figures (ms): ``control_period_jitter_ms_p99_station_quiet`` (median window before the
load), ``control_period_jitter_ms_p99_station_stress`` (median window during it) and
``..._station_stress_worst`` (its worst window): the loop process, measured by the loop.
The station's own responsiveness under the same load: ``stop_answer_ms_p99_station_stress``,
the round trip of ``POST /stop`` every `STOP_PERIOD_S` (the answer comes once the loop
confirmed the stop, or once the station sent its e-stop). Also how many bodies were sent
and how many state reads failed.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np

from .viewers import Viewer

STRESS_VIEWERS = 20
SLOW_READ_S = 2.0
BODY_BYTES = 10 * 1024 * 1024
BODY_PERIOD_S = 1.0
POLL_HZ = 10.0
STOP_PERIOD_S = 0.5


def poll_jitter(
    rest: httpx.Client, seconds: float, closing: threading.Event | None = None
) -> tuple[list[float], int]:
    """``loop.jitter_ms_p99`` from ``GET /state`` at `POLL_HZ` for ``seconds``; the
    readings and the number of failed reads."""
    readings: list[float] = []
    errors = 0
    period, deadline = 1.0 / POLL_HZ, time.monotonic()
    end = deadline + seconds
    while time.monotonic() < end and not (closing and closing.is_set()):
        try:
            response = rest.get("/state")
            response.raise_for_status()
            value = response.json()["loop"]["jitter_ms_p99"]
            if value is not None:
                readings.append(float(value))
        except (httpx.HTTPError, KeyError, ValueError):
            errors += 1
        deadline += period
        time.sleep(max(0.0, deadline - time.monotonic()))
    return readings, errors


class BigBodies(threading.Thread):
    """POST /targets with a `BODY_BYTES` body every `BODY_PERIOD_S` seconds."""

    def __init__(self, rest_factory: Callable[[], httpx.Client]) -> None:
        super().__init__(daemon=True)
        self.rest_factory = rest_factory
        self.sent = 0
        self._closing = threading.Event()

    def run(self) -> None:
        body = b'{"left": "' + b"x" * BODY_BYTES + b'"}'
        headers = {"Content-Type": "application/json"}
        with self.rest_factory() as rest:
            while not self._closing.is_set():
                try:
                    rest.post("/targets", content=body, headers=headers)
                    self.sent += 1
                except httpx.HTTPError:
                    pass
                self._closing.wait(BODY_PERIOD_S)

    def close(self) -> None:
        self._closing.set()
        self.join(timeout=30.0)


class StopProbe(threading.Thread):
    """``POST /stop`` every `STOP_PERIOD_S`, keeping each answer's round trip, ms."""

    def __init__(self, rest_factory: Callable[[], httpx.Client]) -> None:
        super().__init__(daemon=True)
        self.rest_factory = rest_factory
        self.rtt_ms: list[float] = []
        self._closing = threading.Event()

    def run(self) -> None:
        with self.rest_factory() as rest:
            while not self._closing.wait(STOP_PERIOD_S):
                start = time.perf_counter()
                with contextlib.suppress(httpx.HTTPError):
                    if rest.post("/stop", json={}).status_code == 200:
                        self.rtt_ms.append((time.perf_counter() - start) * 1000)

    def close(self) -> None:
        self._closing.set()
        self.join(timeout=30.0)


def station_stress_figures(
    api_url: str, operator_token: str, viewer_token: str, seconds: float = 10.0
) -> dict[str, Any]:
    """The figures above for the backend serving ``api_url`` (``http://host:port``)."""
    ws_url = api_url.replace("http", "ws", 1) + "/api/v1/ws"

    def rest() -> httpx.Client:
        headers = {"Authorization": f"Bearer {operator_token}"}
        return httpx.Client(base_url=f"{api_url}/api/v1", headers=headers, timeout=30.0)

    with rest() as poller:
        quiet, quiet_errors = poll_jitter(poller, seconds / 2)
        viewers = [Viewer(ws_url, viewer_token) for _ in range(STRESS_VIEWERS)]
        bodies, stops = BigBodies(rest), StopProbe(rest)
        slow = Viewer(ws_url, viewer_token, pace_s=SLOW_READ_S)
        load: list[Any] = [*viewers, slow, bodies, stops]
        for thread in load:
            thread.start()
        try:
            for viewer in viewers:
                viewer.connected.wait(10.0)
            stressed, stress_errors = poll_jitter(poller, seconds)
        finally:
            for thread in load:
                thread.close()
    if not quiet or not stressed:
        raise RuntimeError("GET /state gave no loop timing (is the loop running?)")
    return {
        "control_period_jitter_ms_p99_station_quiet": round(float(np.median(quiet)), 3),
        "control_period_jitter_ms_p99_station_stress": round(float(np.median(stressed)), 3),
        "control_period_jitter_ms_p99_station_stress_worst": round(max(stressed), 3),
        "stop_answer_ms_p99_station_stress": (
            round(float(np.percentile(stops.rtt_ms, 99)), 1) if stops.rtt_ms else None
        ),
        "station_stress_bodies_sent": bodies.sent,
        "station_stress_state_read_errors": quiet_errors + stress_errors,
    }
