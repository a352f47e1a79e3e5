"""`uw3hil bench --only soak`: the whole rig under real use for a long while.

The rig as shipped (no tolerant settings), the operator's page open in Chromium, four
viewers on the WebSocket, and a scripted operator cycling through what an operator does:
a tele-operated jog of the shoulder, an assisted motion to an object that is let run to
its goal, another stopped from the page half way, and a pause. Nothing is injected, so
every fault the backend latches, and every watchdog or fault state of the controller, is
spurious. Reported:

- ``soak_spurious_faults``: fault events in the backend's log, plus controller states
  WATCHDOG / FAULT seen in the emulator's truth;
- ``soak_feedback_gap_ms_max``: the oldest the joint feedback was at any cycle of the
  backend's loop (its own figure, from GET /state);
- ``soak_control_period_jitter_ms_p99`` (the median of the 1-s windows) and ``_worst``;
- ``soak_cycles``: how many rounds of the pattern ran, and the minutes.
"""

from __future__ import annotations

import contextlib
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from ..browser import launch_chromium, open_page
from ..processes import Rig, make_tokens, running_sim
from .stops import (
    STOP_MARKS_JS,
    at_rest,
    go_to,
    json_of,
    prepare_operator,
    progress_at_least,
    stop_poses,
    wait,
)
from .viewers import rest, viewers

JOG_RAD_S = 0.1  # joint 1, well inside its limit
JOG_S = 2.0
TELEOP_PERIOD_S = 0.1  # the deadman is 0.3 s
PAUSE_S = 2.0


def _progress(text: str) -> None:
    print(f"bench: soak: {text}", file=sys.stderr, flush=True)


class Watch(threading.Thread):
    """Once a second: the loop's figures from GET /state, the controller's true state."""

    def __init__(self, rig: Rig, name: str) -> None:
        super().__init__(daemon=True)
        self.rig, self.name = rig, name
        self.jitter: list[float] = []
        self.gap_ms = 0.0
        self.bad_states: dict[str, int] = {}
        self.faults: dict[float, str] = {}
        """The backend's fault events by their time (GET /events keeps only the newest)."""
        self._closing = threading.Event()

    def run(self) -> None:
        last = None
        with rest(self.rig, self.name) as client:
            while not self._closing.wait(1.0):
                with contextlib.suppress(httpx.HTTPError, KeyError, TypeError):
                    loop = client.get("/state").json()["loop"]
                    self.jitter.append(float(loop["jitter_ms_p99"]))
                    self.gap_ms = max(self.gap_ms, float(loop.get("feedback_age_ms_max") or 0))
                    for event in client.get("/events").json():
                        if event["kind"] == "fault":
                            self.faults[event["time_s"]] = event["text"]
                with contextlib.suppress(Exception):
                    state = self.rig.truth()["controller_state"]
                    if state in ("WATCHDOG", "FAULT") and state != last:  # each latch once
                        self.bad_states[state] = self.bad_states.get(state, 0) + 1
                    last = state

    def close(self) -> None:
        self._closing.set()
        self.join(timeout=5.0)


def _jog(client: httpx.Client) -> None:
    json_of(client.put("/mode", json={"mode": "teleop"}), "mode teleop")
    joint_1 = json_of(client.get("/state"), "GET /state")["joints"][0]["position_rad"]
    sign = -1.0 if joint_1 > 0 else 1.0
    end = time.monotonic() + JOG_S
    while time.monotonic() < end:
        velocities = [sign * JOG_RAD_S, 0.0, 0.0, 0.0, 0.0, 0.0]
        json_of(client.post("/teleop", json={"velocities_rad_s": velocities}), "POST /teleop")
        time.sleep(TELEOP_PERIOD_S)
    wait(lambda: at_rest(client), 10.0, "the jog to end")


def _round(page: Any, client: httpx.Client, poses: list[dict], k: int) -> None:
    """One round of the pattern: jog, an assisted motion to its goal, one stopped."""
    _jog(client)
    json_of(client.put("/mode", json={"mode": "assist"}), "mode assist")
    duration = go_to(client, poses[k % 2])
    wait(lambda: at_rest(client), duration + 30.0, "the motion to reach its goal")
    go_to(client, poses[(k + 1) % 2])
    wait(lambda: progress_at_least(client, 0.5), 60.0, "the motion half way")
    page.locator("#btn-stop").click()
    wait(lambda: at_rest(client), 15.0, "the arm to hold after the stop")
    time.sleep(PAUSE_S)


def soak_figures(minutes: float = 10.0, workdir: Path | None = None) -> dict:
    from playwright.sync_api import sync_playwright

    tokens = make_tokens(("soak-operator", "operator"), ("soak-viewer", "viewer"))
    poses = stop_poses()
    with contextlib.ExitStack() as stack:
        if workdir is None:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="uw3hil-")))
        _progress(f"{minutes:g} min: the rig, the page in Chromium, 4 viewers, a scripted operator")
        rig = stack.enter_context(running_sim(workdir, tokens))
        stack.enter_context(viewers(rig, "soak-viewer"))
        browser = launch_chromium(stack.enter_context(sync_playwright()))
        stack.callback(browser.close)
        page = open_page(browser, rig.page_url("soak-operator"), STOP_MARKS_JS)
        watch = Watch(rig, "soak-viewer")
        watch.start()
        stack.callback(watch.close)
        client = stack.enter_context(rest(rig, "soak-operator"))
        prepare_operator(client)
        start, rounds, failed = time.monotonic(), 0, []
        while time.monotonic() - start < minutes * 60.0:
            try:
                _round(page, client, poses, rounds)
            except RuntimeError as exc:  # reported, and the operator carries on
                failed.append(str(exc)[:200])
                _progress(f"round {rounds + 1} failed: {exc}")
                json_of(client.post("/stop", json={}), "POST /stop")
                prepare_operator(client)
            rounds += 1
            _progress(f"round {rounds}, {(time.monotonic() - start) / 60:.1f} min")
        time.sleep(1.5)  # the watch's last look
        watch.close()
    return {
        "soak_spurious_faults": len(watch.faults) + sum(watch.bad_states.values()),
        "soak_fault_texts": sorted(set(watch.faults.values())),
        "soak_controller_fault_states": watch.bad_states,
        "soak_failed_rounds": failed,
        "soak_feedback_gap_ms_max": round(watch.gap_ms, 1),
        "soak_control_period_jitter_ms_p99": round(float(np.median(watch.jitter)), 3),
        "soak_control_period_jitter_ms_p99_worst": round(max(watch.jitter), 3),
        "soak_rounds": rounds,
        "soak_minutes": round((time.monotonic() - start) / 60.0, 1),
    }
