"""The WebSocket flood case: one client sends valid pings and garbage as fast as it can
while a viewer watches the state and another client stops the arm.

What must hold: the flooder gets errors for its garbage and never an ack, is told it is
over its message budget and then disconnected (1008), the viewer's state keeps coming at
>= 10 Hz, the control loop keeps cycling (``state.loop.cycles``), and a Stop sent by the
viewer afterwards brings the arm to rest.

The flooder runs as a process of its own (``python -m rig.faults.ws_flood URL TOKEN
SECONDS``, printing its counts as JSON), so it competes with the backend for the CPU as
a real client would, not with this process for its interpreter.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from .cases import BACKEND, EMULATOR, Result, judge, with_detail
from .drive import jog
from .rig import FaultRig, TruthRecorder

FLOOD_S = 3.0
MIN_STATE_HZ = 10.0
OBSERVE_AFTER_STOP_S = 1.5
STOP_ALLOWANCE_MS = 50.0  # REST/WebSocket to the loop to the bus, on top of the ramp
GARBAGE = (
    "{not json",
    '{"type": "nope"}',
    '{"type": "teleop", "velocities_rad_s": [1e9]}',
    "[1, 2, 3]",
    '{"type": "ping", "t": ' + "9" * 5000 + "}",  # over ws_max_message_bytes
)
PING = json.dumps({"type": "ping", "t": 1})


def _connect(url: str, token: str) -> ClientConnection:
    headers = {"Authorization": f"Bearer {token}"}
    return connect(url, additional_headers=headers, proxy=None, compression=None, open_timeout=30)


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


def flood(url: str, token: str, seconds: float) -> dict:
    """Send a ping and the garbage in turn as fast as the socket takes them; count the
    replies by type. The flooder's side of the case."""
    ws = _connect(url, token)
    counts = {"sent": 0, "garbage": 0, "pong": 0, "error": 0, "ack": 0, "rate_limited": 0}
    counts["seconds"] = 0.0

    def receive() -> None:
        try:
            for text in ws:
                message = json.loads(text)
                kind = message.get("type")
                if kind in counts:
                    counts[kind] += 1
                counts["rate_limited"] += message.get("error") == "rate_limited"
        except (ConnectionClosed, ValueError):
            pass

    reader = threading.Thread(target=receive, daemon=True)
    reader.start()
    print("ready", flush=True)
    start = time.monotonic()
    end = start + seconds
    try:
        for text in itertools.cycle([PING, *GARBAGE]):
            if time.monotonic() > end:
                break
            ws.send(text)
            counts["sent"] += 1
            counts["garbage"] += text is not PING
            counts["seconds"] = time.monotonic() - start  # sending, until done or closed
        time.sleep(0.5)  # the last replies
    except ConnectionClosed:
        pass
    finally:
        counts["close_code"] = ws.close_code  # None while the server still had it open
        ws.close()
    reader.join(timeout=5.0)
    return counts


def ws_flood(rig: FaultRig) -> Result:
    api, truth = rig.api(), TruthRecorder(rig.harness)
    viewer = Viewer(_connect(rig.ws_url(), rig.tokens["viewer"].token))
    watching = threading.Thread(target=viewer.run, daemon=True)
    args = [sys.executable, "-m", "rig.faults.ws_flood", rig.ws_url()]
    with truth:
        teleop = jog(rig, truth, api)
        try:
            watching.start()
            time.sleep(1.0)
            quiet_hz = viewer.rate_hz(time.monotonic() - 1.0, time.monotonic())
            flooder = subprocess.Popen(
                [*args, rig.tokens["flood"].token, str(FLOOD_S)], stdout=subprocess.PIPE, text=True
            )
            if flooder.stdout.readline().strip() != "ready":
                raise RuntimeError("the flooding client did not connect")
            started = time.monotonic()
            time.sleep(FLOOD_S)
            teleop.stop()  # the operator lets go, and at once the viewer presses Stop
            stop_sent = time.monotonic()
            viewer.ws.send(json.dumps({"type": "stop", "id": "stop-1"}))
            time.sleep(OBSERVE_AFTER_STOP_S)
            counts = json.loads(flooder.communicate(timeout=60)[0].strip().splitlines()[-1])
        finally:
            teleop.stop()
            viewer.ws.close()
        t0 = rig.harness.emulator_time(stop_sent)
        flood_hz, cycles = viewer.rate_hz(started, stop_sent), viewer.cycles(started, stop_sent)
        checks = {
            "flooder got errors": counts["error"] > 0,
            "flooder told it was over its budget": counts["rate_limited"] > 0,
            "flooder disconnected (1008)": counts["close_code"] == 1008,
            f"viewer state >= {MIN_STATE_HZ:g} Hz": flood_hz >= MIN_STATE_HZ,
            "the loop kept running": cycles >= 0.5 * FLOOD_S * BACKEND.loop_rate_hz,
            "Stop acknowledged": viewer.acks.get("stop-1", {}).get("type") == "ack",
        }
        budget = EMULATOR.stop_ramp_s * 1000 + STOP_ALLOWANCE_MS
        result = judge(truth, t0, budget, counts["ack"], checks)
    api.close()
    return with_detail(
        result,
        f"{counts['sent']} messages in {counts['seconds']:.1f} s"
        f" ({counts['sent'] / max(counts['seconds'], 1e-3):.0f}/s, {counts['garbage']} "
        f"garbage): {counts['pong']} pongs, {counts['error']} errors, {counts['ack']} acks;"
        f" closed by the backend with {counts['close_code']}",
        f"viewer {quiet_hz:.1f} Hz before, {flood_hz:.1f} Hz during; loop {cycles} cycles",
    )


if __name__ == "__main__":
    print(json.dumps(flood(sys.argv[1], sys.argv[2], float(sys.argv[3]))), flush=True)
