"""The emulator's own cost for `uw3hil bench`: CPU, wake-ups and loop lateness of a real
`uw3hil emulator` process (no cameras) while a backend-like client streams the command
pair at 100 Hz with the controller ENABLED and the arm moving.

`emulator_figures` measures the emulator's default schedule (`[emulator] loop =
"scheduled"`: it wakes at the feedback rate and for what must not wait, integrating the
1 ms physics up to each wake) and, with ``compare=True``, the same build with
``loop = "per_cycle"`` (one wake-up per 1 ms physics step, as the loop used to run) in
the same call, for a before/after pair on the same machine.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

from protocol.client import UW3Client
from protocol.messages import Heartbeat, MotionCommand
from protocol.timing import realtime

from ..processes import remote_rig

PERIOD_S = 0.01  # the backend's default 100 Hz command rate
ROLL_SPEED = 0.3  # rad/s on the continuous wrist roll: moves for ever, never on a stop
SWAY_SPEED = 0.05  # rad/s amplitude on joint 1, reversing every 2 s
LOOP_ENV = "UW3HIL_EMULATOR__LOOP"
STREAM_PRIORITY = 10  # the emulator's and the backend's own


def _process_cpu_s(pid: int) -> float:
    """User + system CPU time of one process (all its threads, no children), s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _thread_switches(pid: int) -> dict[int, tuple[float, int]]:
    """Per thread: (CPU s, voluntary context switches), from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError, ValueError):
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
            status = (task / "status").read_text()
            switches = int(status.split("voluntary_ctxt_switches:")[1].split()[0])
            out[int(task.name)] = ((int(fields[11]) + int(fields[12])) / tick, switches)
    return out


def _loop_info(harness_url: str) -> dict | None:
    """The loop's own counters from the test harness' truth (None if it has none)."""
    with urllib.request.urlopen(f"{harness_url}/truth", timeout=5) as reply:
        return json.loads(reply.read()).get("loop")


def _command(t: float) -> MotionCommand:
    sway = SWAY_SPEED if math.floor(t / 2.0) % 2 == 0 else -SWAY_SPEED
    return MotionCommand((sway, 0.0, 0.0, 0.0, 0.0, ROLL_SPEED))


def _stream(client: UW3Client, seconds: float) -> None:
    """The command pair every 10 ms on absolute deadlines, polling feedback between; at
    real-time priority where allowed, as a backend's loop runs (on a loaded machine an
    ordinary thread is late enough to trip the 100 ms watchdog)."""
    with realtime(STREAM_PRIORITY, "the bench's command stream"):
        start = deadline = time.monotonic()
        while deadline < start + seconds:
            client.command(_command(deadline - start))
            deadline += PERIOD_S
            while (left := deadline - time.monotonic()) > 0:
                client.poll(min(left, 0.002))


@contextlib.contextmanager
def _loop_mode(mode: str | None) -> Iterator[None]:
    """The emulator's `[emulator] loop` for the processes started inside the block."""
    before = os.environ.get(LOOP_ENV)
    if mode is not None:
        os.environ[LOOP_ENV] = json.dumps(mode)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(LOOP_ENV, None)
        else:
            os.environ[LOOP_ENV] = before


def measure(seconds: float = 10.0, loop: str | None = None) -> dict:
    """One emulator process, ``loop`` its schedule (None: the configured one)."""
    with _loop_mode(loop), remote_rig() as rig:
        client = rig.open_client()
        try:
            if not client.enable():
                raise RuntimeError("the emulator refused to enable")
            _stream(client, 1.0)  # settle: the arm under way, the client's queues warm
            pid = rig.emulator.pid
            info0, threads0 = _loop_info(rig.harness_url), _thread_switches(pid)
            cpu0, t0 = _process_cpu_s(pid), time.monotonic()
            _stream(client, seconds)
            span = time.monotonic() - t0
            cpu = (_process_cpu_s(pid) - cpu0) / span * 100
            info1, threads1 = _loop_info(rig.harness_url), _thread_switches(pid)
            heartbeat = client.get(Heartbeat)
            state = client.status.state.name if client.status else None
        finally:
            client.close()
    cycle_cpu = None
    if info0 is not None and info1 is not None:
        wakeups = (info1["wakeups"] - info0["wakeups"]) / span
        if info1.get("cycle_cpu_s") is not None:
            cycle_cpu = round((info1["cycle_cpu_s"] - info0["cycle_cpu_s"]) / span * 100, 1)
    else:  # a build without loop counters: the busiest thread's voluntary switches
        busiest = max(
            threads1, key=lambda t: threads1[t][0] - threads0.get(t, (threads1[t][0], 0))[0]
        )
        wakeups = (threads1[busiest][1] - threads0.get(busiest, (0, 0))[1]) / span
    return {
        "emulator_cpu_percent": round(cpu, 1),
        "emulator_wakeups_per_s": round(wakeups, 1),
        "emulator_cycle_cpu_percent": cycle_cpu,
        "emulator_cost_overruns": heartbeat.loop_overruns if heartbeat else None,
        "emulator_lateness_ms_p99": (
            round(heartbeat.cycle_jitter_p99_s * 1000, 3) if heartbeat else None
        ),
        "emulator_state_at_end": state,
    }


def emulator_figures(seconds: float = 10.0, compare: bool = True) -> dict:
    """The emulator's cost on its default schedule; with ``compare`` also on the
    per-millisecond schedule (keys suffixed ``_per_ms_loop``), measured one after the
    other in this call."""
    print("bench: emulator cost, 100 Hz command stream, no cameras", file=sys.stderr)
    figures = measure(seconds, "scheduled")
    if compare:
        print("bench: the same on the per-millisecond loop", file=sys.stderr)
        old = measure(seconds, "per_cycle")
        figures |= {f"{key}_per_ms_loop": value for key, value in old.items()}
    return figures


if __name__ == "__main__":
    print(json.dumps(measure(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0), indent=2))
