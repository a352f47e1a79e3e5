"""Bench section "replay": the timing of `uw3hil replay` on a log recorded off the rig.

The emulator runs as its own process on the `remote` bus and is driven at 100 Hz for a
few seconds while a `Recorder` writes the traffic as candump `.log` and Vector `.asc`.
Each file is then read back and played by `Player` (from a thread at the command's
real-time priority) onto a python-can `virtual` bus, where a receive thread at the same
priority stamps every arrival with the monotonic clock. The figure is the error of each
arrival against its recorded offset from the first frame (the acceptance: within 1 ms);
the player's own lateness at each send is reported next to it (the arrival error adds
the bus and the receiver's wake-up to it).

A replay cannot be more punctual than the machine lets any program be, so the same run
also measures the baseline: how late a process of its own at the same priority wakes
from 1 ms sleeps while the replay runs.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np

from protocol.bus import open_bus
from protocol.timing import realtime

from ..processes import remote_rig
from ..recording import Recorder
from ..replay import REALTIME_PRIORITY, Player, Result, read_log, schedule
from .wire import CommandStream

RECORD_S = 4.0
FORMATS = (".log", ".asc")
PROBE_PERIOD_S = 1e-3
_channels = itertools.count()


class SleepProbe:
    """Wake-up lateness of 1 ms sleeps in a process of its own at the replay's priority:
    what any program here could get, without the replay's code or its GIL."""

    CODE = (
        "import contextlib, os, sys, time\n"
        "with contextlib.suppress(AttributeError, OSError):\n"
        f"    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({REALTIME_PRIORITY}))\n"
        "late, end = [], time.monotonic() + float(sys.argv[1])\n"
        "print('ready', flush=True)\n"
        "while time.monotonic() < end:\n"
        "    t = time.monotonic(); time.sleep(float(sys.argv[2]))\n"
        "    late.append(time.monotonic() - t - float(sys.argv[2]))\n"
        "print(' '.join(map(str, late)))\n"
    )

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.late_s: list[float] = []

    def __enter__(self) -> SleepProbe:
        args = [sys.executable, "-c", self.CODE, str(self.seconds), str(PROBE_PERIOD_S)]
        self.process = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
        if self.process.stdout.readline().strip() != "ready":
            raise RuntimeError("the sleep probe did not start")
        return self

    def __exit__(self, *_: object) -> None:
        out, _ = self.process.communicate(timeout=60)
        self.late_s = [float(v) for v in out.split()]


def record(directory: Path) -> list[Path]:
    """The rig's traffic while a client streams zero commands at 100 Hz to an enabled
    emulator, written in every format of ``FORMATS``."""
    paths = [directory / f"rig{suffix}" for suffix in FORMATS]
    with remote_rig() as rig:
        tap = open_bus("remote", rig.channel)
        client = rig.open_client()
        try:
            with Recorder(tap, paths):
                if not client.enable():
                    raise RuntimeError("the emulator refused to enable")
                CommandStream(client).run(RECORD_S)
        finally:
            client.close()
            tap.shutdown()
    return paths


def arrival_errors(path: Path) -> tuple[list[float], Result, list[float]]:
    """(|arrival - first arrival - recorded offset| per frame, what the player measured
    itself, the probe's lateness)."""
    plan = schedule(read_log(path))
    channel = f"bench-replay-{next(_channels)}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    arrivals: list[float] = []

    def receive() -> None:
        with realtime(REALTIME_PRIORITY, "the replay's receiver"):  # it must not be late
            while len(arrivals) < len(plan.frames) and rx.recv(2.0) is not None:
                arrivals.append(time.monotonic())

    try:
        receiver = threading.Thread(target=receive)
        with SleepProbe(plan.span_s + 0.5) as probe:
            receiver.start()
            played = Player(tx, plan, realtime_priority=REALTIME_PRIORITY).run()
            receiver.join(timeout=10)
    finally:
        tx.shutdown()
        rx.shutdown()
    if len(arrivals) != len(plan.frames):
        raise RuntimeError(f"{len(plan.frames) - len(arrivals)} replayed frames did not arrive")
    errors = [abs((a - arrivals[0]) - o) for a, o in zip(arrivals, plan.offsets_s, strict=True)]
    return errors, played, probe.late_s


def replay_figures() -> dict:
    ms = 1000.0
    figures: dict = {}
    with tempfile.TemporaryDirectory(prefix="uw3hil-bench-replay-") as directory:
        for path in record(Path(directory)):
            errors, played, late = arrival_errors(path)
            name = path.suffix.lstrip(".")
            figures |= {
                f"replay_{name}_frames": len(errors),
                f"replay_{name}_arrival_error_ms_p99": round(
                    float(np.percentile(errors, 99)) * ms, 3
                ),
                f"replay_{name}_arrival_error_ms_max": round(max(errors) * ms, 3),
                f"replay_{name}_send_lateness_ms_p99": round(played.percentile_ms(99), 3),
                f"replay_{name}_machine_sleep_late_ms_p99": round(
                    float(np.percentile(late, 99)) * ms, 3
                ),
            }
    return figures
