"""The operator station's figures for `uw3hil bench`: `uw3hil sim` (bus server, emulator
with both cameras, backend with its API and page) as separate processes, four viewer
clients on the WebSocket and Debian's Chromium showing the page as the operator.

- ``ws_state_hz``: state messages per second each viewer receives (the mean of the four;
  the slowest viewer's as ``ws_state_hz_min``) over `WINDOW_S`, while every viewer also
  receives both cameras' frames;
- ``video_glass_ms_p95``: capture time (the camera's ``X-Timestamp``, carried in the frame
  header) -> the frame drawn on the page's canvas, as the page measures it itself
  (``window.uw3hil.stats.glass_ms``) over the same window, with each hop's share of it
  (``video_hop_<hop>_ms_p50``/``_p95``, `video_hops`) and ``video_page_fps``;
- ``stop_latency_ms_p99``: the page sends Stop -> the first joint feedback with every
  velocity zero, over `STOP_RUNS` assisted motions stopped at speed (see
  `measure_stop_latency`); ``stop_ramp_ms`` is the controller's safe-stop ramp, which a
  stop has to wait out, so the target reads "< 50 ms + ramp".

"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..browser import CHROMIUM, chromium_executable, launch_chromium, open_page
from ..processes import (
    make_tokens,
    running_sim,
)
from .cpu import rig_cpu_percent
from .stops import STOP_MARKS_JS, STOP_RUNS, measure_stop_latency, wait
from .viewers import LOAD_SETTINGS, Viewer, viewers

log = logging.getLogger("uw3hil.bench")
CPU_SETTLE_S, CPU_WINDOW_S = 3.0, 10.0  # after start-up; the window the CPU is read over
WINDOW_S = 5.0


def _progress(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


def measure_passive(page: Any, clients: list[Viewer]) -> dict:
    """State rate at the viewers and the page's glass-to-glass latency, one window, with
    each hop's share of it and the frames the page drew (`video_hops`)."""
    from .video_hops import page_figures, reset_page_stats

    drawn = reset_page_stats(page)
    states = [c.states for c in clients]
    frames = [c.frames for c in clients]
    start = time.monotonic()
    time.sleep(WINDOW_S)
    span = time.monotonic() - start
    glass = page.evaluate("() => Array.from(window.uw3hil.stats.glass_ms)")
    hops = page_figures(page, drawn, span)
    rates = [(c.states - s) / span for c, s in zip(clients, states, strict=True)]
    fps = [(c.frames - f) / span / 2 for c, f in zip(clients, frames, strict=True)]
    if not glass:
        raise RuntimeError("the page drew no camera frame in the window (stats.glass_ms empty)")
    return {
        "ws_state_hz": round(float(np.mean(rates)), 1),
        "ws_state_hz_min": round(min(rates), 1),
        "ws_viewer_video_fps": round(float(np.mean(fps)), 1),
        "video_glass_ms_p50": round(float(np.percentile(glass, 50)), 1),
        "video_glass_ms_p95": round(float(np.percentile(glass, 95)), 1),
        "video_glass_samples": len(glass),
        **hops,
    }


def operator_figures(workdir: Path | None = None) -> dict:
    """The operator station's figures; {} (with a note) without Playwright or Chromium."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _progress("operator station skipped: Playwright is not installed (pip install -e .[test])")
        return {}
    if chromium_executable() is None:
        _progress(f"operator station skipped: no Chromium ({CHROMIUM}; apt-get install chromium)")
        return {}
    tokens = make_tokens(("bench-operator", "operator"), ("bench-viewer", "viewer"))
    with contextlib.ExitStack() as stack:
        if workdir is None:
            import tempfile

            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="uw3hil-")))
        _progress("operator station: the whole rig with cameras, 4 viewers, Chromium")
        rig = stack.enter_context(running_sim(workdir, tokens, settings=LOAD_SETTINGS))
        time.sleep(CPU_SETTLE_S)
        _progress(f"rig CPU over {CPU_WINDOW_S:.0f} s: cameras streaming, no browser")
        idle = rig_cpu_percent(rig, CPU_WINDOW_S)
        playwright = stack.enter_context(sync_playwright())
        browser = launch_chromium(playwright)
        stack.callback(browser.close)
        page = open_page(browser, rig.page_url("bench-operator"), STOP_MARKS_JS)
        wait(
            lambda: page.evaluate("() => window.uw3hil.stats.glass_ms.length > 20"),
            30.0,
            "the page to draw camera frames",
        )
        _progress(f"rig CPU over {CPU_WINDOW_S:.0f} s: the page open in Chromium")
        with_page = rig_cpu_percent(rig, CPU_WINDOW_S)
        figures = {
            "rig_cpu_percent_idle": idle.pop("total"),
            "rig_cpu_percent_page": with_page.pop("total"),
            "rig_cpu_idle_by_process": idle,
            "rig_cpu_page_by_process": with_page,
        }
        clients = stack.enter_context(viewers(rig, "bench-viewer"))
        _progress(f"state rate and glass-to-glass latency over {WINDOW_S:.0f} s")
        figures |= measure_passive(page, clients)
        _progress(f"stop latency: {STOP_RUNS} assisted motions stopped from the page")
        figures |= measure_stop_latency(rig, page, "bench-operator")
        figures["bench_viewer_clients"] = len(clients)
        errors = [c.error for c in clients if c.error is not None]
        if errors:
            raise RuntimeError(f"a viewer failed during the bench: {errors[0]!r}")
        from .load import LOAD_VIEWERS, load_figures

        _progress(f"under load: {LOAD_VIEWERS} viewers and GET /state at 10 Hz")
        figures |= load_figures(rig, page, "bench-operator", "bench-viewer", clients)
        from .station import station_stress_figures

        _progress("station stress: 20 viewers, a slow client, 10 MB bodies")
        operator, viewer = tokens["bench-operator"].token, tokens["bench-viewer"].token
        figures |= station_stress_figures(rig.api_url, operator, viewer, seconds=20.0)
    return figures
