"""`uw3hil replay`: what is sent, what is reported, and the timing acceptance figure.

The timing logic is checked exactly, with a fake clock whose every sleep oversleeps (no
drift, lateness bounded); the delivery for real on a python-can virtual bus. The wall-clock
figure (the acceptance: 1 ms per frame) is measured by `uw3hil bench --only replay`.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import can
import pytest

from rig.replay import SPIN_S, Player, read_log, schedule

KNOWN = (0x200, 0x201, 0x210, 0x180)  # UW3_JointPos_A/B, UW3_JointVel_A, UW3_Status
UNKNOWN = {0x123: 7, 0x7FF: 3}
EXTENDED = 0x18FF0001  # a J1939-style ID: extended, so never a frame of the DBC
STAMP_RESOLUTION_S = 2e-6  # both writers keep microseconds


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


def test_replay_on_a_virtual_bus_delivers_every_known_frame_in_order(log_file, virtual_pair):
    """Through a real bus and a receive thread: nothing lost, reordered or altered. The
    wall-clock figure (arrival within 1 ms of the recorded offset) is `uw3hil bench --only
    replay`'s, measured next to the machine's own 1 ms sleeps."""
    tx, rx = virtual_pair
    plan = schedule(read_log(log_file))
    received: list[can.Message] = []

    def receive() -> None:
        while len(received) < len(plan.frames) and (msg := rx.recv(2.0)) is not None:
            received.append(msg)

    receiver = threading.Thread(target=receive)
    receiver.start()
    result = Player(tx, plan).run()
    receiver.join(timeout=10)
    expected = expected_frames()
    assert result.sent == len(expected) and result.send_errors == 0
    assert [bytes(m.data) for m in received] == [bytes(m.data) for m in expected], (
        "lost or reordered"
    )
    assert [m.arbitration_id for m in received] == [m.arbitration_id for m in expected]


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
