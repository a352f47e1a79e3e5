"""The controller over the wire, for `uw3hil bench` (section "emulator"): `uw3hil bus` and
`uw3hil emulator` as separate processes on a loopback port of their own, the emulator
driven over the `remote` bus as a backend would:

- round trip: a command frame sent -> the first UW3_Status echoing its alive counter;
- emulator cycle jitter: the p99 of the emulator's own loop lateness, as it reports it
  in UW3_Heartbeat once per 1-s window (median and worst window over the run);
- watchdog stop: the last valid command sent -> the first feedback with every joint
  velocity zero, against the budget watchdog timeout + stop ramp;
- E2E: 1-, 2- and 3-bit corruptions of genuine command frames injected into the live
  command stream; accepted = injected - rejections the emulator counted.
"""

from __future__ import annotations

import itertools
import logging
import random
import sys
import time
from functools import partial

import can
import numpy as np

from emulator.config import EmulatorConfig
from protocol.client import JOINT_PAIRS, UW3Client
from protocol.e2e import COUNTER_MODULO, counter_of
from protocol.messages import (
    N_JOINTS,
    ControllerState,
    Heartbeat,
    JointVelocities,
    MotionCommand,
    RxErrorCounts,
)

from ..processes import remote_rig

log = logging.getLogger("uw3hil.bench")
PERIOD_S = 0.01  # the backend's default 100 Hz command rate
ZERO = MotionCommand((0.0,) * N_JOINTS)
WATCHDOG_TEST_SPEED = 0.2  # rad/s on joint 1 (76 % of its limit), a brisk gross motion


def _progress(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


class CommandStream:
    """Sends the command pair every period and notes when each counter went out."""

    def __init__(self, client: UW3Client) -> None:
        self.client = client
        self.sent_at: dict[int, float] = {}
        self.round_trips: list[float] = []
        self.jitter_windows: list[float] = []
        self._echo = None
        self.last_sent = 0.0
        client.listeners.append(self._on_frame)

    def _on_frame(self, frame, now: float) -> None:
        if frame.name == "UW3_Status":
            echo = int(frame.signals["CmdEchoA"])
            if echo != self._echo and echo in self.sent_at:
                self.round_trips.append(now - self.sent_at.pop(echo))
            self._echo = echo
        elif frame.name == "UW3_Heartbeat":
            self.jitter_windows.append(frame.signals["CycleJitterP99"])

    def run(self, duration: float, command: MotionCommand = ZERO, inject=None) -> None:
        deadline = time.monotonic()
        end = deadline + duration
        while deadline < end:
            frames = self.client.command(command)
            self.last_sent = time.monotonic()
            self.sent_at[counter_of(frames[0].data)] = self.last_sent
            if inject is not None:
                inject()
            deadline += PERIOD_S
            while (left := deadline - time.monotonic()) > 0:
                self.client.poll(min(left, 0.002))


def measure_round_trip(client: UW3Client, duration: float) -> tuple[list[float], list[float]]:
    stream = CommandStream(client)
    stream.run(duration)
    return stream.round_trips, stream.jitter_windows


def _at_rest_since(client: UW3Client, since: float) -> bool:
    """Every joint velocity reported zero in frames received after ``since``."""
    v = client.get(JointVelocities)
    return (
        v is not None
        and not any(v.velocities)
        and min(client.received_at[name] for name in JOINT_PAIRS[JointVelocities]) > since
    )


def measure_watchdog(client: UW3Client, runs: int = 5) -> list[float]:
    stops = []
    stream = CommandStream(client)
    for k in range(runs):
        if not client.enable():
            raise RuntimeError("the emulator refused to enable")
        sign = 1 if k % 2 == 0 else -1
        stream.run(1.0, MotionCommand((WATCHDOG_TEST_SPEED * sign, 0, 0, 0, 0, 0)))
        last_command = stream.last_sent
        stopped = client.wait_for(partial(_at_rest_since, since=last_command), timeout=3.0)
        if not stopped:
            raise RuntimeError("the arm did not stop after the commands stopped")
        stops.append(time.monotonic() - last_command)
        client.wait_for_state(ControllerState.WATCHDOG, timeout=1.0)
    return stops


def _corruptions(n: int, seed: int = 7) -> list[tuple[int, ...]]:
    """All 1-bit flips of a 64-bit frame, then random 2- and 3-bit flips, n in all."""
    rng = random.Random(seed)
    flips = [(b,) for b in range(64)]
    pairs = list(itertools.combinations(range(64), 2))
    triples = list(itertools.combinations(range(64), 3))
    rest = max(0, n - len(flips))
    flips += rng.sample(pairs, rest // 2) + rng.sample(triples, rest - rest // 2)
    return flips[:n]


def _total(errors: RxErrorCounts, previous: RxErrorCounts, totals: dict) -> None:
    for field, width in RxErrorCounts.WIDTHS.items():
        totals[field] += (getattr(errors, field) - getattr(previous, field)) % (1 << width)


def measure_corruption(client: UW3Client, count: int) -> tuple[int, int]:
    """Corrupted copies of genuine frames, a few per cycle so the 10-bit counters sampled
    every 100 ms cannot wrap unseen."""
    if not client.enable():
        raise RuntimeError("the emulator refused to enable")
    flips = _corruptions(count)
    totals = dict.fromkeys(RxErrorCounts.WIDTHS, 0)
    previous = [client.get(RxErrorCounts)]

    def on_frame(frame, now):
        if frame.name == "UW3_RxErrors":
            errors = client.get(RxErrorCounts)
            _total(errors, previous[0], totals)
            previous[0] = errors

    client.listeners.append(on_frame)
    stream = CommandStream(client)
    pending = list(flips)

    def inject() -> None:
        genuine = client.tx.frames(ZERO)  # the next counters, never sent intact
        client.tx.counters = {k: (v - 1) % COUNTER_MODULO for k, v in client.tx.counters.items()}
        for _ in range(min(6, len(pending))):
            bits = pending.pop()
            original = genuine[len(pending) % 2]
            data = bytearray(original.data)
            for b in bits:
                data[b // 8] ^= 1 << (b % 8)
            client.bus.send(
                can.Message(
                    arbitration_id=original.arbitration_id, is_extended_id=False, data=bytes(data)
                )
            )

    stream.run(count / 6 * PERIOD_S + 0.5, inject=inject)
    client.wait_for(lambda c: False, 0.3)  # let the last counters arrive
    client.listeners.remove(on_frame)
    rejected = sum(totals.values())
    log.debug("rejections by kind: %s", totals)
    return len(flips), len(flips) - rejected


def run_bench(duration: float, corrupt: int) -> dict:
    config = EmulatorConfig()
    with remote_rig() as rig:
        client = rig.open_client()
        try:
            _progress(f"round trip and jitter over {duration:.0f} s at 100 Hz")
            if not client.enable():
                raise RuntimeError("the emulator refused to enable")
            round_trips, jitter = measure_round_trip(client, duration)
            _progress("watchdog stop (5 runs)")
            stops = measure_watchdog(client)
            _progress(f"E2E: injecting {corrupt} corrupted frames")
            injected, accepted = measure_corruption(client, corrupt)
            heartbeat = client.get(Heartbeat)
        finally:
            client.close()
    ms = 1000.0
    return {
        "emulator_cycle_jitter_ms_p99": round(float(np.median(jitter)) * ms, 3),
        "emulator_cycle_jitter_ms_p99_worst_window": round(max(jitter) * ms, 3),
        "emulator_loop_overruns": heartbeat.loop_overruns if heartbeat else None,
        "can_roundtrip_ms_p50": round(float(np.percentile(round_trips, 50)) * ms, 3),
        "can_roundtrip_ms_p99": round(float(np.percentile(round_trips, 99)) * ms, 3),
        "can_roundtrip_samples": len(round_trips),
        "watchdog_stop_ms": round(max(stops) * ms, 1),
        "watchdog_stop_from_rad_s": WATCHDOG_TEST_SPEED,
        "watchdog_stop_budget_ms": round((config.watchdog_timeout_s + config.stop_ramp_s) * ms, 1),
        "e2e_corrupt_frames_injected": injected,
        "e2e_corrupt_frames_accepted": accepted,
    }
