"""The figures under load for `uw3hil bench`: the rig of `operator` (``uw3hil sim``,
the page in Chromium as the operator) with 20 WebSocket viewers, each receiving the state
and both cameras, and a REST client polling ``GET /state`` at 10 Hz, while the operator
runs assisted motions and stops them from the page. The added viewers run in a process
of their own: in the bench's process they would share its GIL with the bus probe that
times the stops, and the figure would be the probe's backlog.

- ``control_period_jitter_ms_p99_load``: the backend control loop's wake-up lateness, p99
  over its own 1-s windows as ``GET /state`` reports it (``loop.jitter_ms_p99``), read
  by the poller; the median window during the load, and the worst window as ``..._worst``.
  ``control_period_jitter_ms_p99_quiet`` is the same reading in the same run before the
  load starts (the page and `operator`'s four viewers only): the baseline.
- ``stop_latency_ms_p99_load``: Stop clicked on the page during an assisted motion -> the
  first all-zero joint feedback on the bus, as `stops.measure_stop_latency`
  measures it, `LOAD_STOP_RUNS` times under the load.
"""

from __future__ import annotations

import multiprocessing
import threading
import time
from typing import Any

import numpy as np

from ..processes import Rig
from .stops import measure_stop_latency
from .viewers import Viewer, rest

LOAD_VIEWERS = 20
POLL_HZ = 10.0
QUIET_WINDOW_S = 5.0
LOAD_STOP_RUNS = 10


class StatePoller(threading.Thread):
    """``GET /state`` at `POLL_HZ` (absolute deadlines), keeping each answer's loop
    jitter with the time it was read."""

    def __init__(self, rig: Rig, name: str) -> None:
        super().__init__(daemon=True)
        self.rig, self.name = rig, name
        self.samples: list[tuple[float, float]] = []  # (monotonic time, jitter ms p99)
        self.errors = 0
        self._closing = threading.Event()

    def run(self) -> None:
        period, deadline = 1.0 / POLL_HZ, time.monotonic()
        with rest(self.rig, self.name) as client:
            while not self._closing.is_set():
                try:
                    response = client.get("/state")
                    response.raise_for_status()
                    jitter = response.json()["loop"]["jitter_ms_p99"]
                    self.samples.append((time.monotonic(), float(jitter)))
                except Exception:  # counted and reported; the load must go on
                    self.errors += 1
                deadline += period
                self._closing.wait(max(0.0, deadline - time.monotonic()))

    def since(self, t: float) -> list[float]:
        return [jitter for at, jitter in self.samples if at >= t]

    def close(self) -> None:
        self._closing.set()
        self.join(timeout=5.0)


def load_figures(rig: Rig, page: Any, operator: str, viewer: str, present: list[Viewer]) -> dict:
    """The load figures; ``present`` are viewers already connected (they count towards
    the 20)."""
    poller = StatePoller(rig, viewer)
    poller.start()
    try:
        start = time.monotonic()
        time.sleep(QUIET_WINDOW_S)
        quiet = poller.since(start)
        extra = max(0, LOAD_VIEWERS - len(present))
        with ViewerProcess(rig, viewer, extra) as added:
            start = time.monotonic()
            stops = measure_stop_latency(rig, page, operator, LOAD_STOP_RUNS)
            loaded = poller.since(start)
            failure = added.failure()
        errors = [repr(c.error) for c in present if c.error is not None]
        if failure or errors:
            raise RuntimeError(f"a viewer failed under load: {failure or errors[0]}")
    finally:
        poller.close()
    if not quiet or not loaded:
        raise RuntimeError(f"the poller got no state ({poller.errors} failed requests)")
    return {
        "control_period_jitter_ms_p99_quiet": round(float(np.median(quiet)), 3),
        "control_period_jitter_ms_p99_load": round(float(np.median(loaded)), 3),
        "control_period_jitter_ms_p99_load_worst": round(max(loaded), 3),
        "stop_latency_ms_p99_load": stops["stop_latency_ms_p99"],
        "stop_to_ramp_start_ms_p99_load": stops["stop_to_ramp_start_ms_p99"],
        "stop_latency_ms_p50_load": stops["stop_latency_ms_p50"],
        "stop_runs_load": stops["stop_runs"],
        "load_viewer_clients": len(present) + extra,
        "load_rest_poll_hz": POLL_HZ,
        "load_rest_poll_errors": poller.errors,
    }


class ViewerProcess:
    """``count`` viewers (`viewers.Viewer`) in a child process, until the block
    ends; `failure` is the first viewer's error, or None."""

    def __init__(self, rig: Rig, name: str, count: int) -> None:
        context = multiprocessing.get_context("spawn")
        self._stop = context.Event()
        self._result = context.Queue()
        self._process = context.Process(
            target=_serve_viewers,
            args=(rig.ws_url(), rig.tokens[name].token, count, self._stop, self._result),
            daemon=True,
        )
        self._failure: str | None = None

    def __enter__(self) -> ViewerProcess:
        self._process.start()
        started = self._result.get(timeout=60.0)
        if started != "connected":
            self._process.join(timeout=5.0)
            raise RuntimeError(f"the load's viewers did not connect: {started}")
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._failure = self._result.get(timeout=30.0)
        self._process.join(timeout=10.0)

    def failure(self) -> str | None:
        """Only after the block: whether a viewer failed while it ran."""
        return self._failure


def _serve_viewers(url: str, token: str, count: int, stop: Any, result: Any) -> None:
    clients = [Viewer(url, token) for _ in range(count)]
    for client in clients:
        client.start()
    for client in clients:
        client.connected.wait(30.0)
    errors = [repr(c.error) for c in clients if c.error is not None or not c.connected.is_set()]
    result.put(errors[0] if errors else "connected")
    if not errors:
        stop.wait()
    errors = [repr(c.error) for c in clients if c.error is not None]
    for client in clients:
        client.close()
    result.put(errors[0] if errors else None)
