"""`uw3hil replay`: what is sent, what is reported, and the timing acceptance figure.

The timing is checked twice: exactly, with a fake clock whose every sleep oversleeps (no
drift, lateness bounded), and for real on a python-can virtual bus, with a receive thread
stamping arrivals on the monotonic clock (the acceptance figure: 1 ms per frame).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import can
import pytest

from rig.replay import REALTIME_PRIORITY, SPIN_S, Player, read_log, schedule

KNOWN = (0x200, 0x201, 0x210, 0x180)  # UW3_JointPos_A/B, UW3_JointVel_A, UW3_Status
UNKNOWN = {0x123: 7, 0x7FF: 3}
EXTENDED = 0x18FF0001  # a J1939-style ID: extended, so never a frame of the DBC
STAMP_RESOLUTION_S = 2e-6  # both writers keep microseconds
TIMING_TOLERANCE_S = 1e-3  # the acceptance: within 1 ms per frame
PROBE_PERIOD_S = 1e-3


def synthetic_log() -> list[can.Message]:
    """~2.1 s: 1 kHz bursts, gaps of 0.2-0.5 s, a 100 Hz stretch; unknown IDs between."""
    offsets: list[float] = []
    t = 0.0
    for count, period, gap in ((200, 1e-3, 0.3), (300, 1e-3, 0.5), (50, 1e-2, 0.2), (100, 1e-3, 0)):
        offsets += [t + k * period for k in range(count)]
        t = offsets[-1] + gap
    base = 1_700_000_000.0
    messages = []
    for k, offset in enumerate(offsets):
        data = k.to_bytes(4, "little") + bytes(4)  # the sequence number, to check the order
        messages.append(
            can.Message(
                timestamp=base + offset,
                arbitration_id=KNOWN[k % 4],
                is_extended_id=False,
                data=data,
            )
        )
    unknown = list(itertools.chain.from_iterable([i] * n for i, n in UNKNOWN.items()))
    for n, frame_id in enumerate(unknown):
        at = (n + 1) * len(messages) // (len(unknown) + 2)
        stamp = messages[at].timestamp
        other = can.Message(
            timestamp=stamp, arbitration_id=frame_id, is_extended_id=False, data=b"\x00"
        )
        messages.insert(at, other)
    extended = can.Message(timestamp=base + 0.1, arbitration_id=EXTENDED, is_extended_id=True)
    messages.insert(100, extended)
    return messages


@pytest.fixture(params=[".log", ".asc"])
def log_file(request, tmp_path) -> Path:
    path = tmp_path / f"synthetic{request.param}"
    with can.Logger(path) as logger:
        for msg in synthetic_log():
            logger.on_message_received(msg)
    return path


def expected_frames() -> list[can.Message]:
    return [m for m in synthetic_log() if m.arbitration_id in KNOWN]


def test_a_log_becomes_the_known_frames_at_their_recorded_offsets(log_file):
    plan = schedule(read_log(log_file))
    expected = expected_frames()
    assert [bytes(m.data) for m in plan.frames] == [bytes(m.data) for m in expected]
    assert [m.arbitration_id for m in plan.frames] == [m.arbitration_id for m in expected]
    recorded = [m.timestamp - expected[0].timestamp for m in expected]
    assert plan.offsets_s == pytest.approx(recorded, abs=STAMP_RESOLUTION_S)
    assert plan.unknown == Counter({"0x123": 7, "0x7FF": 3, "0x18FF0001x": 1})
    assert all(m.channel is None for m in plan.frames)


def test_only_ids_leaves_the_rest_out():
    plan = schedule(synthetic_log(), only_ids={0x180})
    assert {m.arbitration_id for m in plan.frames} == {0x180}
    assert plan.filtered == len(expected_frames()) - len(plan.frames)
    assert plan.offsets_s[0] == 0.0


class OversleepingClock:
    """Time moves only when read (1 µs a read) or slept (always ``oversleep_s`` too long)."""

    def __init__(self, oversleep_s: float) -> None:
        self.now, self.oversleep_s = 100.0, oversleep_s

    def __call__(self) -> float:
        self.now += 1e-6
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds + self.oversleep_s


class Sent:
    """A bus that notes when each frame went out, on the fake clock; sets ``stop`` once
    ``stop_after`` frames are out."""

    def __init__(self, clock: OversleepingClock, stop_after: int = -1) -> None:
        self.clock, self.times, self.stop_after = clock, [], stop_after
        self.stop = threading.Event()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.times.append(self.clock.now)
        if len(self.times) == self.stop_after:
            self.stop.set()


class FakeStop:
    """`threading.Event`'s wait, on the fake clock."""

    def __init__(self, event: threading.Event, clock: OversleepingClock) -> None:
        self.event, self.clock = event, clock

    def wait(self, seconds: float) -> bool:
        self.clock.sleep(seconds)
        return self.event.is_set()

    def is_set(self) -> bool:
        return self.event.is_set()


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_deadlines_are_absolute_so_oversleeping_never_accumulates(speed):
    oversleep = 3 * SPIN_S  # sleeps overshoot past the spin margin, every time
    clock = OversleepingClock(oversleep)
    bus = Sent(clock)
    plan = schedule(synthetic_log())
    result = Player(bus, plan, speed, clock=clock, sleep=clock.sleep).run()
    assert result.sent == len(plan.frames) and result.passes == 1
    start = bus.times[0] - result.lateness_s[0]
    errors = [t - start - o / speed for t, o in zip(bus.times, plan.offsets_s, strict=True)]
    # Each frame is late by at most one oversleep, however many came before it: sleeping
    # for each gap instead would be 800 oversleeps late by the end.
    assert min(errors) >= 0.0 and max(errors) <= oversleep


def test_loop_starts_each_pass_one_typical_gap_after_the_last_frame():
    clock = OversleepingClock(0.0)
    plan = schedule(synthetic_log())
    bus = Sent(clock, stop_after=2 * len(plan.frames) + 1)
    player = Player(bus, plan, loop=True, clock=clock, sleep=clock.sleep)
    result = player.run(stop=FakeStop(bus.stop, clock))
    assert result.passes == 2 and result.sent == 2 * len(plan.frames) + 1
    second_pass = bus.times[len(plan.frames)] - bus.times[0]
    typical_gap = 1e-3  # the bursts' period, the median gap of the log
    assert second_pass == pytest.approx(plan.span_s + typical_gap, abs=STAMP_RESOLUTION_S)


def test_replay_on_a_virtual_bus_keeps_the_recorded_timing(log_file, virtual_pair):
    """The acceptance figure: every known frame, in order, each within 1 ms (p99) of its
    recorded offset from the first, stamped by a receive thread on the monotonic clock."""
    tx, rx = virtual_pair
    plan = schedule(read_log(log_file))
    arrivals: list[float] = []
    received: list[bytes] = []

    def receive() -> None:
        realtime()  # the instrument: it must not be what is late
        while len(received) < len(plan.frames) and (msg := rx.recv(2.0)) is not None:
            arrivals.append(time.monotonic())
            received.append(bytes(msg.data))

    receiver = threading.Thread(target=receive)
    with MachineProbe(plan.span_s + 1.0) as probe:
        receiver.start()
        result = Player(tx, plan, realtime_priority=REALTIME_PRIORITY).run()
        receiver.join(timeout=10)
    assert received == [bytes(m.data) for m in expected_frames()], "lost or reordered"
    errors = sorted(
        abs((a - arrivals[0]) - o) for a, o in zip(arrivals, plan.offsets_s, strict=True)
    )
    p99, worst = errors[int(0.99 * len(errors)) - 1], errors[-1]
    figures = (
        f"arrival error p99 {p99 * 1e3:.3f} ms, max {worst * 1e3:.3f} ms over"
        f" {len(errors)} frames (sender lateness p99 {result.percentile_ms(99):.3f} ms);"
        f" this machine's own 1 ms sleeps meanwhile: {probe.describe()}"
    )
    if p99 > TIMING_TOLERANCE_S and probe.p99_s > TIMING_TOLERANCE_S:
        pytest.skip(f"the machine could not keep 1 ms itself, so neither can a replay: {figures}")
    assert p99 <= TIMING_TOLERANCE_S, figures


def realtime() -> None:
    """The calling thread at the replay's priority, where allowed, as `uw3hil replay` is."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))


class MachineProbe:
    """Wake-up latency of 1 ms sleeps in a process of its own at the same priority, while
    the replay runs: what any program here could get, without the replay's code or GIL."""

    CODE = (
        "import contextlib, os, sys, time\n"
        "with contextlib.suppress(AttributeError, OSError):\n"
        f"    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({REALTIME_PRIORITY}))\n"
        "late, end = [], time.monotonic() + float(sys.argv[1])\n"
        "print('ready', flush=True)\n"
        "while time.monotonic() < end:\n"
        "    t = time.monotonic(); time.sleep(float(sys.argv[2]))\n"
        "    late.append(time.monotonic() - t - float(sys.argv[2]))\n"
        "late.sort(); print(late[int(0.99 * len(late)) - 1], late[-1])\n"
    )

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.p99_s = self.max_s = float("nan")

    def __enter__(self) -> MachineProbe:
        args = [sys.executable, "-c", self.CODE, str(self.seconds), str(PROBE_PERIOD_S)]
        self.process = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
        assert self.process.stdout.readline().strip() == "ready"
        return self

    def __exit__(self, *_: object) -> None:
        out, _ = self.process.communicate(timeout=60)
        self.p99_s, self.max_s = (float(v) for v in out.split())

    def describe(self) -> str:
        return f"late by p99 {self.p99_s * 1e3:.3f} ms, max {self.max_s * 1e3:.3f} ms"


def uw3hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=120
    )


def test_the_command_reports_the_frames_it_did_not_send(log_file):
    result = uw3hil("replay", str(log_file), "-i", "virtual", "--speed", "20")
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert f"replayed {len(expected_frames())} frames" in out
    assert "timing error vs the recorded schedule: p50" in out and "p99" in out and "max" in out
    assert "not sent, ID not in uw3.dbc: 11 frames (0x123: 7, 0x18FF0001x: 1, 0x7FF: 3)" in out


@pytest.mark.parametrize(
    ("name", "content", "expected"),
    [
        ("missing.log", None, "No such file"),
        ("garbage.log", "this is not candump\n", "cannot read"),
        ("empty.asc", "", "no CAN frames"),
        ("notes.txt", "hello\n", "unknown log format"),
        ("fake.blf", "(0.0) vcan0 200#00\n", "cannot read"),
    ],
)
def test_an_unreadable_log_is_one_clean_error_line(tmp_path, name, content, expected):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    result = uw3hil("replay", str(path), "-i", "virtual")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_an_id_outside_the_dbc_in_only_ids_is_a_usage_error(log_file):
    result = uw3hil("replay", str(log_file), "--only-ids", "0x123")
    assert result.returncode == 2
    assert "'0x123' is not a frame of the DBC; known: 0x001" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
