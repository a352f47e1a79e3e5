"""The operator station's figures for `uw3hil bench`: `uw3hil sim` (bus server, emulator
with both cameras, backend with its API and page) as separate processes, four viewer
clients on the WebSocket and Debian's Chromium showing the page as the operator.

- ``ws_state_hz``: state messages per second each viewer receives (the mean of the four;
  the slowest viewer's as ``ws_state_hz_min``) over `WINDOW_S`, while every viewer also
  receives both cameras' frames;
- ``video_glass_ms_p95``: capture time (the camera's ``X-Timestamp``, carried in the frame
  header) -> the frame drawn on the page's canvas, as the page measures it itself
  (``window.uw3hil.stats.glass_ms``) over the same window, with each hop's share of it
  (``video_hop_<hop>_ms_p50``/``_p95``, `bench_video_hops`) and ``video_page_fps``;
- ``stop_latency_ms_p99``: the page sends Stop -> the first joint feedback with every
  velocity zero, over `STOP_RUNS` assisted motions stopped at speed (see
  `measure_stop_latency`); ``stop_ramp_ms`` is the controller's safe-stop ramp, which a
  stop has to wait out, so the target reads "< 50 ms + ramp".

The rig helpers here (`running_sim`, `launch_chromium`) also start the rig and the browser
for the page's tests (tests/frontend).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from protocol.bus import open_bus
from protocol.client import JOINT_PAIRS, UW3Client
from protocol.messages import ControllerState, ControlMode, JointVelocities
from protocol.timing import go_realtime, wait_until

from .bench_cpu import rig_cpu_percent
from .processes import ApiToken, Rig, RigError, RigOptions, make_tokens, start_rig, stop_rig

log = logging.getLogger("uw3hil.bench")
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage")
VIEWPORT = {"width": 1280, "height": 800}
RIG_START_ATTEMPTS = 2  # a cold start on a busy machine can outlast the launcher's waits
PAGE_READY_TIMEOUT_S = 60.0
CPU_SETTLE_S, CPU_WINDOW_S = 3.0, 10.0  # after start-up; the window the CPU is read over
VIEWER_CLIENTS = 4
# The load runs put twenty-odd viewers on one token, past the station's per-token cap (8):
# the caps are raised for them, the rest of the configuration is as shipped.
LOAD_SETTINGS = {
    "UW3HIL_BACKEND__API__WS_MAX_CONNECTIONS_PER_TOKEN": "64",
    "UW3HIL_BACKEND__API__WS_MAX_CONNECTIONS": "128",
}
WINDOW_S = 5.0
STOP_RUNS = 20
STOP_AT_PROGRESS = 0.35  # the assisted motion is at speed here (quintic profile)
PROBE_PRIORITY = 10  # SCHED_FIFO, as the rig's own loops, where allowed
STOP_WAIT_S = 15.0  # longest wait for all-zero feedback after a stop (under load too)


def _progress(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


# -- the browser ---------------------------------------------------------------------------
def chromium_executable() -> str | None:
    """Debian's chromium (Playwright's own browser download is not used), or None."""
    if os.access(CHROMIUM, os.X_OK):
        return CHROMIUM
    return shutil.which("chromium")


def launch_chromium(playwright: Any) -> Any:
    """Headless Chromium through Playwright; raises RuntimeError when there is none."""
    executable = chromium_executable()
    if executable is None:
        raise RuntimeError(
            f"no Chromium: neither {CHROMIUM} nor `chromium` on PATH (apt-get install chromium)"
        )
    return playwright.chromium.launch(
        executable_path=executable, args=list(CHROMIUM_ARGS), headless=True
    )


# -- the rig -------------------------------------------------------------------------------
def rest(rig: Rig, name: str, timeout: float = 10.0) -> httpx.Client:
    """An HTTP client for the rig's `/api/v1` with the bearer token of ``name``."""
    return httpx.Client(
        base_url=f"{rig.api_url}/api/v1",
        headers={"Authorization": f"Bearer {rig.tokens[name].token}"},
        timeout=timeout,
    )


@contextlib.contextmanager
def running_sim(
    workdir: Path, tokens: dict[str, ApiToken], settings: dict[str, str] | None = None
) -> Iterator[Rig]:
    """The whole rig as `uw3hil sim` starts it (bus server, emulator with both cameras,
    backend with the API and the page), through the same launcher, on free loopback ports,
    with ``tokens`` as its only tokens, working in ``workdir`` (its logs and databases land
    there, nothing in the source tree). ``settings``: configuration overrides
    (``UW3HIL_SECTION__KEY``); none by default, so what is measured is the rig as shipped."""
    options = RigOptions(
        video=True, backend=True, tokens=tokens, settings=settings or {}, workdir=workdir
    )
    for attempt in range(1, RIG_START_ATTEMPTS + 1):
        try:
            rig = start_rig(options)
            break
        except RigError:
            if attempt == RIG_START_ATTEMPTS:
                raise
            log.warning("the rig did not come up (logs in %s); trying again", workdir)
    try:
        yield rig
    finally:
        stop_rig(rig)


# -- the viewers ---------------------------------------------------------------------------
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


# -- the joint feedback --------------------------------------------------------------------
class FeedbackWatch(threading.Thread):
    """The controller's joint velocity feedback on the rig's bus, stamped with time.time()
    (the clock the page's Date.now() reads) as each frame is taken in."""

    def __init__(self, interface: str, channel: str) -> None:
        super().__init__(daemon=True)
        self.client = UW3Client(open_bus(interface, channel), clock=time.time)
        self.samples: list[tuple[float, float, bool]] = []
        """(received, the older of the pair's receive times, every velocity zero)."""
        self.stopping: list[float] = []
        """When each UW3_Status saying the controller is on its stop ramp was received:
        HOLD mode, or a state that is not ENABLED (a stop the controller is carrying out)."""
        self._closing = threading.Event()
        self.client.listeners.append(self._on_frame)

    def _on_frame(self, frame: Any, now: float) -> None:
        if frame.name == "UW3_Status":
            status = self.client.status
            moving = status.state == ControllerState.ENABLED and status.mode == ControlMode.VELOCITY
            if not moving:
                self.stopping.append(now)
            return
        if frame.name not in JOINT_PAIRS[JointVelocities]:
            return
        velocities = self.client.get(JointVelocities)
        if velocities is None:
            return
        since = min(self.client.received_at[n] for n in JOINT_PAIRS[JointVelocities])
        self.samples.append((now, since, not any(velocities.velocities)))

    def run(self) -> None:
        # The probe times the stops: it must not queue behind the bench's other threads.
        go_realtime(PROBE_PRIORITY, "the bench's bus probe")
        while not self._closing.is_set():
            self.client.poll(0.01)

    def first_stop_report_after(self, t: float) -> float | None:
        """When the controller first reported its stop ramp begun, after ``t``."""
        return next((now for now in list(self.stopping) if now > t), None)

    def first_zero_after(self, t: float) -> float | None:
        """When both JointVel frames received after ``t`` first reported all zero."""
        for now, since, zero in list(self.samples):
            if since > t and zero:
                return now
        return None

    def close(self) -> None:
        self._closing.set()
        self.join(timeout=2.0)
        # python-can-remote reads one more message at shutdown and fails on a binary one
        with contextlib.suppress(UnicodeDecodeError):
            self.client.close()


# -- the page ------------------------------------------------------------------------------
# Before the page's own scripts: when Stop is pressed and when the page sends it (on the
# WebSocket or as POST /stop), in the page's Date.now() (epoch ms, the machine's clock).
STOP_MARKS_JS = """
(() => {
  const marks = (window.__uw3hilStopMarks = {press: [], sent: []});
  document.addEventListener('pointerdown', (event) => {
    if (event.target instanceof Element && event.target.closest('#btn-stop')) {
      marks.press.push(Date.now());
    }
  }, true);
  const send = WebSocket.prototype.send;
  WebSocket.prototype.send = function (data) {
    if (typeof data === 'string' && data.includes('stop')) {
      try { if (JSON.parse(data).type === 'stop') marks.sent.push(Date.now()); } catch (e) {}
    }
    return send.call(this, data);
  };
  const fetchOriginal = window.fetch;
  window.fetch = function (input, init) {
    const url = typeof input === 'string' ? input : (input && input.url) || '';
    if (/\\/api\\/v1\\/stop$/.test(url)) marks.sent.push(Date.now());
    return fetchOriginal.call(this, input, init);
  };
})();
"""


def open_page(browser: Any, url: str, init_script: str | None = None) -> Any:
    """A fresh context at 1280x800 with the page at ``url``, once `window.uw3hil.ready`."""
    context = browser.new_context(viewport=VIEWPORT)
    if init_script:
        context.add_init_script(init_script)
    page = context.new_page()
    page.goto(url, timeout=PAGE_READY_TIMEOUT_S * 1000)
    page.wait_for_function(
        "() => window.uw3hil && window.uw3hil.ready && window.uw3hil.state",
        timeout=PAGE_READY_TIMEOUT_S * 1000,
    )
    return page


def wait(predicate: Callable[[], Any], timeout: float, what: str, poll_s: float = 0.05) -> Any:
    if value := wait_until(predicate, timeout, poll_s):
        return value
    raise RuntimeError(f"timed out after {timeout:.0f} s waiting for {what}")


# -- the measurements ----------------------------------------------------------------------
def measure_passive(page: Any, clients: list[Viewer]) -> dict:
    """State rate at the viewers and the page's glass-to-glass latency, one window, with
    each hop's share of it and the frames the page drew (`bench_video_hops`)."""
    from .bench_video_hops import page_figures, reset_page_stats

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


def _ok(response: httpx.Response, what: str) -> dict:
    if response.status_code != 200:
        raise RuntimeError(f"{what}: HTTP {response.status_code} {response.text}")
    return response.json()


def _at_rest(rest: httpx.Client) -> bool:
    state = _ok(rest.get("/state"), "GET /state")
    return state["activity"] == "hold" and all(
        abs(j["velocity_rad_s"]) < 1e-3 for j in state["joints"]
    )


def _prepare_operator(rest: httpx.Client) -> None:
    _ok(rest.post("/control/acquire", json={}), "take control")
    state = _ok(rest.get("/state"), "GET /state")
    if state["controller"]["state"] != "ENABLED" or state["fault"]:
        _ok(rest.post("/enable", json={}), "enable")
        wait(
            lambda: _ok(rest.get("/state"), "GET /state")["controller"]["state"] == "ENABLED",
            10.0,
            "the controller to enable",
        )
    _ok(rest.put("/mode", json={"mode": "assist"}), "mode assist")


def _go_to(rest: httpx.Client, taps: dict) -> float:
    """Target from ``taps``, plan, go; the plan's duration, s."""
    _ok(rest.post("/targets", json=taps), "POST /targets")
    preview = _ok(rest.post("/plan", json={}), "POST /plan")
    _ok(rest.post("/go", json={"plan_id": preview["plan_id"]}), "POST /go")
    return float(preview["duration_s"])


def _stop_poses() -> list[dict]:
    """Taps of two reachable objects to move between (the default object and one 0.3 m
    to its right), projected through the rig's calibration."""
    from protocol.cameras import Cameras
    from protocol.config import load_section

    from .scenes import DEFAULT_OBJECT, ideal_taps

    cameras = load_section("cameras", Cameras)
    other = DEFAULT_OBJECT.copy()
    other[:3, 3] += (0.0, -0.3, 0.0)

    def as_json(raw: dict) -> dict:
        return {side: {k: list(raw[side][k]) for k in "txy"} for side in raw}

    return [as_json(ideal_taps(cameras, pose)) for pose in (DEFAULT_OBJECT, other)]


def _progress_at_least(rest: httpx.Client, fraction: float) -> bool:
    motion = _ok(rest.get("/state"), "GET /state")["motion"] or {}
    return motion.get("progress", 0.0) >= fraction


def _one_stop(page: Any, rest: httpx.Client, watch: FeedbackWatch, taps: dict) -> tuple:
    """One assisted motion stopped from the page at speed: (send -> all-zero feedback,
    press -> send), s."""
    _go_to(rest, taps)
    wait(lambda: _progress_at_least(rest, STOP_AT_PROGRESS), 30.0, "the motion", poll_s=0.02)
    since_ms = time.time() * 1000.0 - 1.0  # a retry of an earlier stop is sent before this
    page.locator("#btn-stop").click()
    sent = wait(
        lambda: page.evaluate(
            "(t) => window.__uw3hilStopMarks.sent.find((m) => m >= t) ?? null", since_ms
        ),
        5.0,
        "the page to send the stop",
    )
    press = page.evaluate(
        "(t) => window.__uw3hilStopMarks.press.find((m) => m >= t) ?? null", since_ms
    )
    zero = wait(lambda: watch.first_zero_after(sent / 1000.0), STOP_WAIT_S, "all-zero feedback")
    ramp = wait(lambda: watch.first_stop_report_after(sent / 1000.0), 5.0, "the stop's status")
    wait(lambda: _at_rest(rest), 10.0, "the arm to hold after the stop")
    dispatch = (sent - (press if press is not None else sent)) / 1000.0
    return zero - sent / 1000.0, dispatch, ramp - sent / 1000.0


def measure_stop_latency(rig: Rig, page: Any, operator: str, runs: int = STOP_RUNS) -> dict:
    """Stop pressed in the page during assisted motions -> the first all-zero joint
    feedback on the bus.

    The page's operator (REST with the same token: the same principal holds control) first
    moves the arm to the default object, then, ``runs`` times, plans and starts a motion to
    the other of two objects and, once the motion is `STOP_AT_PROGRESS` through, Stop is
    pressed on the page with a real mouse click. The page's send of the stop (its
    WebSocket send or POST /stop, Date.now()) starts the clock; the first JointVel_A/_B
    pair, both received after it, with every velocity zero (time.time() in this process,
    the same machine clock) stops it."""
    from emulator.config import EmulatorConfig
    from protocol.config import load_section

    poses = _stop_poses()
    watch = FeedbackWatch("remote", rig.channel)
    watch.start()
    try:
        with rest(rig, operator) as client:
            _prepare_operator(client)
            duration = _go_to(client, poses[0])
            wait(lambda: _at_rest(client), duration + 30, "the arm to reach the first object")
            runs_s = [_one_stop(page, client, watch, poses[(k + 1) % 2]) for k in range(runs)]
    finally:
        watch.close()
    latencies, dispatch, ramp = (np.array(c) * 1000.0 for c in zip(*runs_s, strict=True))
    return {
        "stop_latency_ms_p99": round(float(np.percentile(latencies, 99)), 1),
        "stop_to_ramp_start_ms_p99": round(float(np.percentile(ramp, 99)), 1),
        "stop_latency_ms_p50": round(float(np.percentile(latencies, 50)), 1),
        "stop_page_dispatch_ms_p99": round(float(np.percentile(dispatch, 99)), 1),
        "stop_ramp_ms": round(load_section("emulator", EmulatorConfig).stop_ramp_s * 1000.0, 1),
        "stop_runs": len(latencies),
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
        from .bench_load import LOAD_VIEWERS, load_figures

        _progress(f"under load: {LOAD_VIEWERS} viewers and GET /state at 10 Hz")
        figures |= load_figures(rig, page, "bench-operator", "bench-viewer", clients)
        from .bench_station import station_stress_figures

        _progress("station stress: 20 viewers, a slow client, 10 MB bodies")
        operator, viewer = tokens["bench-operator"].token, tokens["bench-viewer"].token
        figures |= station_stress_figures(rig.api_url, operator, viewer, seconds=20.0)
    return figures
