"""The WebSocket flood case: one client sends valid pings and garbage as fast as it can
while a viewer watches the state and another client stops the arm.

What must hold: the flooder gets an answer per message it may get one for (pongs and
errors, never an ack for garbage), the viewer's state keeps coming at >= 10 Hz, the
control loop keeps cycling (``state.loop.cycles``), and a Stop sent by the viewer in the
middle of it all brings the arm to rest.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from dataclasses import dataclass, field

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from .cases import BACKEND, EMULATOR, Result, judge, with_detail
from .drive import go_realtime, jog
from .rig import FaultRig, Token, TruthRecorder

FLOOD_S = 3.0
MIN_STATE_HZ = 10.0
GARBAGE = (
    "{not json",
    '{"type": "nope"}',
    '{"type": "teleop", "velocities_rad_s": [1e9]}',
    "[1, 2, 3]",
    '{"type": "ping", "t": ' + "9" * 5000 + "}",  # over ws_max_message_bytes
)
OBSERVE_AFTER_STOP_S = 1.5
STOP_ALLOWANCE_MS = 50.0  # REST/WebSocket to the loop to the bus, on top of the ramp


def _connect(rig: FaultRig, token: Token) -> ClientConnection:
    headers = {"Authorization": f"Bearer {token.token}"}
    return connect(
        rig.ws_url(), additional_headers=headers, proxy=None, compression=None, open_timeout=30
    )


@dataclass
class Viewer:
    """Counts state messages (with the loop's cycle count) and keeps acks by id."""

    ws: ClientConnection
    states: list[tuple[float, int]] = field(default_factory=list)
    acks: dict = field(default_factory=dict)

    def run(self) -> None:
        try:
            for text in self.ws:
                if isinstance(text, bytes):
                    continue
                message = json.loads(text)
                if message["type"] == "state":
                    self.states.append((time.monotonic(), message["loop"]["cycles"]))
                elif message["type"] in ("ack", "error"):
                    self.acks[message.get("id")] = message
        except ConnectionClosed:
            pass

    def rate_hz(self, t0: float, t1: float) -> float:
        return sum(t0 <= t <= t1 for t, _ in self.states) / (t1 - t0)

    def cycles(self, t0: float, t1: float) -> int:
        inside = [c for t, c in self.states if t0 <= t <= t1]
        return inside[-1] - inside[0] if len(inside) > 1 else 0


@dataclass
class Flooder:
    ws: ClientConnection
    sent: int = 0
    garbage: int = 0
    replies: dict = field(default_factory=lambda: {"pong": 0, "error": 0, "ack": 0})
    stop: threading.Event = field(default_factory=threading.Event)

    def send(self) -> None:
        go_realtime()  # as fast as it can: do not let the scheduler pace it
        messages = itertools.cycle([json.dumps({"type": "ping", "t": 1}), *GARBAGE])
        try:
            while not self.stop.is_set():
                text = next(messages)
                self.ws.send(text)
                self.sent += 1
                self.garbage += '"ping", "t": 1}' not in text
        except ConnectionClosed:
            pass

    def receive(self) -> None:
        try:
            for text in self.ws:
                kind = json.loads(text).get("type")
                if kind in self.replies:
                    self.replies[kind] += 1
        except (ConnectionClosed, ValueError):
            pass


def ws_flood(rig: FaultRig) -> Result:
    api, truth = rig.api(), TruthRecorder(rig.harness)
    viewer = Viewer(_connect(rig, rig.tokens["viewer"]))
    flooder = Flooder(_connect(rig, rig.tokens["flood"]))
    threads = [threading.Thread(target=f, daemon=True) for f in (viewer.run, flooder.receive)]
    sender = threading.Thread(target=flooder.send, daemon=True)
    with truth:
        teleop = jog(rig, truth, api)
        try:
            for thread in threads:
                thread.start()
            time.sleep(1.0)
            quiet_hz = viewer.rate_hz(time.monotonic() - 1.0, time.monotonic())
            started = time.monotonic()
            sender.start()
            time.sleep(FLOOD_S)
            teleop.stop()  # the operator lets go, and at once the viewer presses Stop
            stop_sent = time.monotonic()
            viewer.ws.send(json.dumps({"type": "stop", "id": "stop-1"}))
            time.sleep(OBSERVE_AFTER_STOP_S)
            flood_hz = viewer.rate_hz(started, stop_sent)
            cycles = viewer.cycles(started, stop_sent)
        finally:
            teleop.stop()
            flooder.stop.set()
            sender.join(timeout=5.0)
            for ws in (viewer.ws, flooder.ws):
                ws.close()
        t0 = rig.harness.emulator_time(stop_sent)
        ack = viewer.acks.get("stop-1", {})
        expected_cycles = 0.5 * FLOOD_S * BACKEND.loop_rate_hz
        checks = {
            "flooder got errors": flooder.replies["error"] > 0,
            f"viewer state >= {MIN_STATE_HZ:g} Hz": flood_hz >= MIN_STATE_HZ,
            "the loop kept running": cycles >= expected_cycles,
            "Stop acknowledged": ack.get("type") == "ack",
        }
        budget = EMULATOR.stop_ramp_s * 1000 + STOP_ALLOWANCE_MS
        result = judge(truth, t0, budget, flooder.replies["ack"], checks)
    api.close()
    rate = flooder.sent / FLOOD_S
    return with_detail(
        result,
        f"{flooder.sent} messages ({rate:.0f}/s, {flooder.garbage} garbage): "
        f"{flooder.replies['pong']} pongs, {flooder.replies['error']} errors",
        f"viewer {quiet_hz:.1f} Hz before, {flood_hz:.1f} Hz during; loop {cycles} cycles",
    )
