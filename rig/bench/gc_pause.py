"""The garbage collector's full sweep in a process that has built a backend, before and
after `freeze_startup_objects`: how many objects it walks and how long it holds the GIL
(every thread of the process, the control loop's too, waits that long). Run as its own
process (``python -m rig.bench.gc_pause``, or `run_probe` from another), so the caller's
objects stay collectable; prints one JSON object."""

from __future__ import annotations

import gc
import json
import statistics
import subprocess
import sys
import time

import can

from backend.app import Backend
from backend.config import BackendConfig
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.timing import freeze_startup_objects

SWEEPS = 7


def full_sweep_ms() -> float:
    """The median of a few full collections, ms."""
    times = []
    for _ in range(SWEEPS):
        start = time.perf_counter()
        gc.collect()
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times)


def run_probe(timeout_s: float = 120.0) -> dict:
    """This module as a process of its own: its JSON object (RuntimeError with the
    probe's error output if it fails)."""
    done = subprocess.run(
        [sys.executable, "-m", __name__], capture_output=True, text=True, timeout=timeout_s
    )
    if done.returncode != 0:
        raise RuntimeError(f"the collector probe failed: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    bus = can.Bus(interface="virtual", channel="gc-pause")
    backend = Backend(bus, BackendConfig(), load_section("cameras", Cameras))
    try:
        gc.collect()
        swept_before, ms_before = len(gc.get_objects()), full_sweep_ms()
        freeze_startup_objects()
        swept_after, ms_after = len(gc.get_objects()), full_sweep_ms()
    finally:
        backend.close()
    print(
        json.dumps(
            {
                "swept_before": swept_before,
                "swept_after": swept_after,
                "frozen": gc.get_freeze_count(),
                "full_sweep_ms_before": round(ms_before, 2),
                "full_sweep_ms_after": round(ms_after, 3),
            }
        )
    )


if __name__ == "__main__":
    main()
