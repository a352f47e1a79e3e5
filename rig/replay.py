"""`uw3hil replay`: a recorded CAN log played back onto a bus with its original timing.

Every frame goes out on an absolute deadline (start + recorded offset / speed, monotonic
clock): a late frame never delays the next ones, so errors do not add up over a long log.
The sender sleeps to just before each deadline and spins the rest; docs/recording-and-
replay.md compares this with `can.MessageSync` and relative sleeps, measured.

Only frames of ``protocol/uw3.dbc`` are sent: a replay must not put traffic on a rig's
bus that none of its nodes defines. The others are counted per ID and reported.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import threading
import time
from array import array
from collections import Counter
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import can

from protocol import DBC_PATH
from protocol.cli_args import add_bus_arguments, bus_from_args
from protocol.codec import load_database
from protocol.timing import realtime

log = logging.getLogger("uw3hil.replay")
SPIN_S = 0.0002
"""Sleep until this long before a deadline, then spin: about a sleep's overshoot on an idle
machine. No longer: on a busy one a spinning sender uses up its share of the CPU and then
waits longer for it (see the docs' figures), and it holds the GIL meanwhile."""
LOOP_GAP_FALLBACK_S = 0.1
"""Gap between two passes of ``--loop`` when the log has no two frames apart in time."""
REALTIME_PRIORITY = 10
"""SCHED_FIFO priority of the sender where the OS allows it, as the emulator's and the
backend's loops have by default: at normal priority a replay waits behind them."""
PROGRESS_EVERY_S = 1.0
PROGRESS_SLACK_S = 0.005  # progress is drawn only when the next deadline is this far off


class LogUnreadable(ValueError):
    """The log cannot be read as CAN frames; the message names the file and the reason."""


@dataclass(frozen=True)
class Schedule:
    """The frames to send and when, read from a log before anything is sent."""

    frames: list[can.Message]
    offsets_s: list[float]
    """Recorded time of each frame after the first one sent, never decreasing."""
    unknown: Counter[str] = field(default_factory=Counter)
    """Frames not sent because their ID is not in the DBC, by ID (``0x123``)."""
    filtered: int = 0
    """Frames of the DBC left out by ``only_ids``."""
    error_frames: int = 0

    @property
    def span_s(self) -> float:
        return self.offsets_s[-1] if self.offsets_s else 0.0


def frame_id(text: str) -> int:
    """An ``--only-ids`` entry: ``0x100``, ``256`` or a message name of the DBC."""
    by_name = {m.name: m.frame_id for m in load_database().messages}
    value = by_name.get(text)
    if value is None:
        with contextlib.suppress(ValueError):
            value = int(text, 0)
    if value not in by_name.values():
        known = ", ".join(f"0x{i:03X}" for i in sorted(by_name.values()))
        raise argparse.ArgumentTypeError(f"{text!r} is not a frame of the DBC; known: {known}")
    return value


def _label(msg: can.Message) -> str:
    return f"0x{msg.arbitration_id:08X}x" if msg.is_extended_id else f"0x{msg.arbitration_id:03X}"


def read_log(path: str | Path) -> list[can.Message]:
    """Every message of a log python-can reads (.log, .asc, .blf, .csv, ...)."""
    try:
        with can.LogReader(path) as reader:
            messages = list(reader)
    except Exception as exc:  # each reader fails its own way; wrapped once, here.
        raise LogUnreadable(f"cannot read {path}: {exc}") from exc
    if not messages:
        raise LogUnreadable(f"cannot read {path}: no CAN frames in it")
    return messages


def schedule(messages: Iterable[can.Message], only_ids: Collection[int] | None = None) -> Schedule:
    known = {m.frame_id for m in load_database().messages}
    frames: list[can.Message] = []
    stamps: list[float] = []
    unknown: Counter[str] = Counter()
    filtered = error_frames = 0
    for msg in messages:
        if msg.is_error_frame:
            error_frames += 1
        elif msg.is_extended_id or msg.arbitration_id not in known:
            unknown[_label(msg)] += 1
        elif only_ids is not None and msg.arbitration_id not in only_ids:
            filtered += 1
        else:
            msg.channel = None  # SocketCAN sends a frame naming a channel to that channel
            frames.append(msg)
            stamps.append(msg.timestamp)
    offsets: list[float] = []
    latest = stamps[0] if stamps else 0.0
    for stamp in stamps:
        latest = max(latest, stamp)  # merged channels may step back; never send early
        offsets.append(latest - stamps[0])
    return Schedule(frames, offsets, unknown, filtered, error_frames)


@dataclass
class Result:
    """What a replay did; lateness is measured just before each send."""

    sent: int = 0
    passes: int = 0
    send_errors: int = 0
    last_error: str | None = None
    lateness_s: array = field(default_factory=lambda: array("d"))

    def percentile_ms(self, q: float) -> float:
        """Nearest-rank percentile of the lateness, in ms (0 with nothing sent)."""
        if not self.lateness_s:
            return 0.0
        ordered = sorted(self.lateness_s)
        return 1e3 * ordered[min(len(ordered) - 1, max(0, round(q / 100 * len(ordered)) - 1))]


class Player:
    """Sends a `Schedule` onto a bus; `run` blocks until done, ``stop`` is set, or Ctrl-C."""

    def __init__(
        self,
        bus: can.BusABC,
        plan: Schedule,
        speed: float = 1.0,
        loop: bool = False,
        progress: Callable[[Result, float], None] | None = None,
        realtime_priority: int = 0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], object] = time.sleep,
    ) -> None:
        if speed <= 0:
            raise ValueError(f"speed must be > 0, not {speed:g}")
        self.bus, self.plan, self.speed, self.loop = bus, plan, speed, loop
        self.progress, self.clock, self.sleep = progress, clock, sleep
        self.realtime_priority = realtime_priority
        self.result = Result()
        gaps = sorted(b - a for a, b in pairwise(plan.offsets_s) if b > a)
        self.loop_period_s = plan.span_s + (gaps[len(gaps) // 2] if gaps else LOOP_GAP_FALLBACK_S)

    def run(self, stop: threading.Event | None = None) -> Result:
        """Sends the schedule from the calling thread, at ``realtime_priority`` for the
        time it takes where the OS allows it."""
        with realtime(self.realtime_priority, "the replay"):
            return self._send(stop)

    def _send(self, stop: threading.Event | None) -> Result:
        clock, result = self.clock, self.result
        wait = self.sleep if stop is None else stop.wait  # True from stop.wait: stopped
        start = clock() + SPIN_S  # the first frame is on its deadline too
        last_progress = start
        while self.plan.frames and (not result.passes or self.loop):
            base = start + result.passes * self.loop_period_s / self.speed
            for msg, offset in zip(self.plan.frames, self.plan.offsets_s, strict=True):
                deadline = base + offset / self.speed
                remaining = deadline - clock()
                if self.progress and remaining > PROGRESS_SLACK_S:
                    if deadline - last_progress > PROGRESS_EVERY_S:
                        self.progress(result, (deadline - start) * self.speed)
                        last_progress = deadline
                    remaining = deadline - clock()
                if remaining > SPIN_S and wait(remaining - SPIN_S) is True:
                    return result
                while (now := clock()) < deadline:
                    pass
                result.lateness_s.append(now - deadline)
                try:
                    self.bus.send(msg)
                    result.sent += 1
                except can.CanError as exc:  # one lost frame does not end a replay
                    result.send_errors += 1
                    result.last_error = str(exc)
                if stop is not None and stop.is_set():
                    return result
            result.passes += 1
        return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="recorded log: .log (candump), .asc, .blf, .csv")
    add_bus_arguments(parser)
    parser.add_argument(
        "--speed", type=_speed, default=1.0, help="time scale: 2 plays twice as fast (default 1)"
    )
    parser.add_argument(
        "--only-ids",
        nargs="+",
        type=frame_id,
        metavar="ID",
        help="send only these frames (0x100, 256 or a DBC message name)",
    )
    parser.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=REALTIME_PRIORITY,
        metavar="N",
        help=f"SCHED_FIFO priority where allowed, 0 = normal (default {REALTIME_PRIORITY})",
    )
    parser.epilog = (
        "Frames with an ID not in protocol/uw3.dbc are not sent, but counted in the summary."
        " Exit status: 0; 1 when frames could not be sent; 2 when the log cannot be read."
    )


def _speed(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, not {text}")
    return value


def summary(log: str, plan: Schedule, result: Result, speed: float) -> list[str]:
    passes = f"{result.passes} pass{'es' if result.passes != 1 else ''}"
    lines = [
        f"replayed {result.sent} frames of {log} ({plan.span_s:.3f} s recorded,"
        f" speed {speed:g}x, {passes})",
        f"timing error vs the recorded schedule: p50 {result.percentile_ms(50):.3f} ms,"
        f" p99 {result.percentile_ms(99):.3f} ms, max {result.percentile_ms(100):.3f} ms",
    ]
    if plan.unknown:
        ids = ", ".join(f"{i}: {n}" for i, n in sorted(plan.unknown.items()))
        lines.append(
            f"not sent, ID not in {DBC_PATH.name}: {sum(plan.unknown.values())} frames ({ids})"
        )
    if plan.filtered:
        lines.append(f"not sent, not in --only-ids: {plan.filtered} frames")
    if plan.error_frames:
        lines.append(f"not sent, error frames: {plan.error_frames}")
    if result.send_errors:
        lines.append(f"send failed: {result.send_errors} frames (last: {result.last_error})")
    return lines


def _draw(result: Result, at_s: float) -> None:
    sys.stderr.write(f"\rreplay: {at_s:8.1f} s, {result.sent} frames sent")
    sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    only = None if args.only_ids is None else frozenset(args.only_ids)
    plan = schedule(read_log(args.log), only)
    bus = bus_from_args(args)
    tty = sys.stderr.isatty()
    progress = _draw if tty else None
    player = Player(bus, plan, args.speed, args.loop, progress, args.realtime_priority)
    try:
        player.run()
    except KeyboardInterrupt:
        pass  # the normal end of --loop; the summary covers what was sent
    finally:
        bus.shutdown()
        if tty:
            sys.stderr.write("\n")
    print("\n".join(summary(args.log, plan, player.result, args.speed)))
    return 1 if player.result.send_errors else 0
