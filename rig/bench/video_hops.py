"""Where a camera frame's time goes between render and glass, hop by hop, as the page in
Chromium measures it (docs/api.md, "Video: hops and budget").

The page asks for frame header version 2, which carries per frame when the camera server
began writing it (its ``X-Served-Timestamp``) and when the backend's camera client had it,
besides the capture and relay times; the page adds when its WebSocket handler took the
frame in and when it was drawn. All are readings of the one machine clock (time.time() in
Python, Date.now() in the page), so each difference is that hop's share:

- ``capture_to_served``: render and encode the cameras, then wait for the server's writer;
- ``served_to_received``: the MJPEG stream to the backend's camera client;
- ``received_to_relayed``: in the backend, until this page's turn on its WebSocket;
- ``relayed_to_page``: the WebSocket to the page's handler;
- ``page_to_drawn``: decode, then the next animation frame draws it.

`video_hop_figures` reads them over one window from a running rig's page (the operator
benchmark's), with the glass latency (capture -> drawn) of the same frames and how many
frames each view drew.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

HOPS = (
    "capture_to_served",
    "served_to_received",
    "received_to_relayed",
    "relayed_to_page",
    "page_to_drawn",
)
SPLITS = ("page_to_decoded",)  # part of page_to_drawn: the decode alone
WINDOW_S = 5.0
CAMERAS = ("left", "right")

RESET_JS = """() => {
  const s = window.uw3hil.stats;
  s.glass_ms.length = 0;
  for (const list of Object.values(s.video.hops_ms)) list.length = 0;
  s.video.stale = {arrival: 0, decoded: 0, draw: 0};
  s.video.superseded = 0;
  s.video.received = 0;
  return {...s.frames};
}"""
READ_JS = """() => {
  const s = window.uw3hil.stats;
  return {glass: Array.from(s.glass_ms), frames: {...s.frames},
          video: JSON.parse(JSON.stringify(s.video))};
}"""


def reset_page_stats(page: Any) -> dict[str, int]:
    """Forget the page's latency samples; the frames drawn per view so far."""
    return page.evaluate(RESET_JS)


def page_figures(page: Any, drawn_before: dict[str, int], span_s: float) -> dict:
    """The hop and glass percentiles since `reset_page_stats`, over ``span_s`` seconds."""
    seen = page.evaluate(READ_JS)
    figures: dict[str, float | int] = {}
    for hop in HOPS + SPLITS:
        samples = seen["video"]["hops_ms"].get(hop) or []
        for q in (50, 95):
            value = float(np.percentile(samples, q)) if samples else float("nan")
            figures[f"video_hop_{hop}_ms_p{q}"] = round(value, 1)
    glass = seen["glass"]
    for q in (50, 95):
        value = float(np.percentile(glass, q)) if glass else float("nan")
        figures[f"video_hop_glass_ms_p{q}"] = round(value, 1)
    drawn = [seen["frames"][c] - drawn_before.get(c, 0) for c in CAMERAS]
    figures["video_page_fps"] = round(sum(drawn) / len(CAMERAS) / span_s, 1)
    figures["video_page_stale_dropped"] = int(sum(seen["video"]["stale"].values()))
    figures["video_page_superseded"] = int(seen["video"]["superseded"])
    figures["video_hop_samples"] = len(glass)
    return figures


def _dead(rig: Any) -> list[str]:
    """The rig's programs that have exited (a `rig.processes.Rig` or a single-process sim)."""
    if hasattr(rig, "dead"):
        return rig.dead()
    process = getattr(rig, "process", None)
    return ["uw3hil sim"] if process is not None and process.poll() is not None else []


def video_hop_figures(rig: Any, page: Any, seconds: float = WINDOW_S) -> dict:
    """Each hop's p50 and p95 (ms) over ``seconds`` of the page showing both cameras:
    ``video_hop_<hop>_ms_p50`` / ``_p95`` for the hops above, ``video_hop_glass_ms_*``
    (their sum per frame), ``video_page_fps`` (frames drawn per view per second) and the
    frames the page dropped as too old or passed over for a newer one."""
    before = reset_page_stats(page)
    start = time.monotonic()
    time.sleep(seconds)
    span = time.monotonic() - start
    if dead := _dead(rig):
        raise RuntimeError(f"{', '.join(dead)} exited during the video window:\n{rig.log_tail()}")
    figures = page_figures(page, before, span)
    if not figures["video_hop_samples"]:
        raise RuntimeError("the page drew no camera frame in the window")
    return figures
