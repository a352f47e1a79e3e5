"""Stops pressed in the page during assisted motions, timed on the bus (`uw3hil bench`,
section "operator", and the soak): Stop sent -> the controller reports its stop ramp
begun -> the first joint feedback with every velocity zero."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np

from protocol.bus import open_bus
from protocol.client import JOINT_PAIRS, UW3Client
from protocol.messages import ControllerState, ControlMode, JointVelocities
from protocol.timing import go_realtime, wait_until

from ..processes import Rig
from .viewers import rest

STOP_RUNS = 20
STOP_AT_PROGRESS = 0.35  # the assisted motion is at speed here (quintic profile)
PROBE_PRIORITY = 10  # SCHED_FIFO, as the rig's own loops, where allowed
STOP_WAIT_S = 15.0  # longest wait for all-zero feedback after a stop (under load too)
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


def wait(predicate: Callable[[], Any], timeout: float, what: str, poll_s: float = 0.05) -> Any:
    if value := wait_until(predicate, timeout, poll_s):
        return value
    raise RuntimeError(f"timed out after {timeout:.0f} s waiting for {what}")


def json_of(response: httpx.Response, what: str) -> dict:
    if response.status_code != 200:
        raise RuntimeError(f"{what}: HTTP {response.status_code} {response.text}")
    return response.json()


def at_rest(rest: httpx.Client) -> bool:
    state = json_of(rest.get("/state"), "GET /state")
    return state["activity"] == "hold" and all(
        abs(j["velocity_rad_s"]) < 1e-3 for j in state["joints"]
    )


def prepare_operator(rest: httpx.Client) -> None:
    json_of(rest.post("/control/acquire", json={}), "take control")
    state = json_of(rest.get("/state"), "GET /state")
    if state["controller"]["state"] != "ENABLED" or state["fault"]:
        json_of(rest.post("/enable", json={}), "enable")
        wait(
            lambda: json_of(rest.get("/state"), "GET /state")["controller"]["state"] == "ENABLED",
            10.0,
            "the controller to enable",
        )
    json_of(rest.put("/mode", json={"mode": "assist"}), "mode assist")


def go_to(rest: httpx.Client, taps: dict) -> float:
    """Target from ``taps``, plan, go; the plan's duration, s."""
    json_of(rest.post("/targets", json=taps), "POST /targets")
    preview = json_of(rest.post("/plan", json={}), "POST /plan")
    json_of(rest.post("/go", json={"plan_id": preview["plan_id"]}), "POST /go")
    return float(preview["duration_s"])


def stop_poses() -> list[dict]:
    """Taps of two reachable objects to move between (the default object and one 0.3 m
    to its right), projected through the rig's calibration."""
    from protocol.cameras import Cameras
    from protocol.config import load_section

    from ..scenes import DEFAULT_OBJECT, ideal_taps

    cameras = load_section("cameras", Cameras)
    other = DEFAULT_OBJECT.copy()
    other[:3, 3] += (0.0, -0.3, 0.0)

    def as_json(raw: dict) -> dict:
        return {side: {k: list(raw[side][k]) for k in "txy"} for side in raw}

    return [as_json(ideal_taps(cameras, pose)) for pose in (DEFAULT_OBJECT, other)]


def progress_at_least(rest: httpx.Client, fraction: float) -> bool:
    motion = json_of(rest.get("/state"), "GET /state")["motion"] or {}
    return motion.get("progress", 0.0) >= fraction


def _one_stop(page: Any, rest: httpx.Client, watch: FeedbackWatch, taps: dict) -> tuple:
    """One assisted motion stopped from the page at speed: (send -> all-zero feedback,
    press -> send), s."""
    go_to(rest, taps)
    wait(lambda: progress_at_least(rest, STOP_AT_PROGRESS), 30.0, "the motion", poll_s=0.02)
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
    wait(lambda: at_rest(rest), 10.0, "the arm to hold after the stop")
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

    poses = stop_poses()
    watch = FeedbackWatch("remote", rig.channel)
    watch.start()
    try:
        with rest(rig, operator) as client:
            prepare_operator(client)
            duration = go_to(client, poses[0])
            wait(lambda: at_rest(client), duration + 30, "the arm to reach the first object")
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
