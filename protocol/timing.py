"""The loop runners of the CAN nodes: they only keep time.

`FixedRateRunner` (the backend's control loop, and the emulator's per-millisecond mode):
deadlines are absolute (start + k * period on the monotonic clock), so lateness does not
accumulate; a cycle that starts more than one period late counts as an overrun and the
missed deadlines are skipped rather than run back to back.

`ScheduledRunner` (the emulator): the cycle itself returns the absolute time it next
needs to run, and any thread may ask for an earlier wake-up (`wake`). Lateness is the
wake-up time minus the earliest of the two that was due; a wake-up later than that by
more than the stated tolerance is an overrun.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from typing import TypeVar

import numpy as np

log = logging.getLogger(__name__)

T = TypeVar("T")

Cycle = Callable[[float, float], None]
"""One loop iteration: ``cycle(now, period)`` with ``now`` on the monotonic clock."""


def wait_until(predicate: Callable[[], T], timeout: float, poll_s: float = 0.005) -> T:
    """The first truthy value of ``predicate`` within ``timeout`` s (polled every
    ``poll_s``), else its last, falsy, value: asked once more at the deadline."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            return value
        time.sleep(poll_s)


def go_normal() -> None:
    """Ordinary scheduling for the calling thread (always allowed): for a process a
    real-time one starts, which would inherit its policy (a renderer at SCHED_FIFO would
    starve the machine)."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def go_realtime(priority: int, what: str, reset_on_fork: bool = False) -> bool:
    """SCHED_FIFO at ``priority`` for the calling thread (and the threads it starts
    later, which inherit it), where the OS allows it (root, CAP_SYS_NICE or an rtprio
    limit); else it carries on at normal priority and says so, once per ``what``. With
    ``reset_on_fork`` the processes it starts begin at normal priority. 0 = normal."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    policy = os.SCHED_FIFO | (os.SCHED_RESET_ON_FORK if reset_on_fork else 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        if what not in _refused:
            _refused.add(what)
            log.warning("no real-time priority for %s (%s); timing may jitter", what, exc)
        return False
    return True


_refused: set[str] = set()


def freeze_startup_objects() -> None:
    """Once a process has built what it keeps (modules, models, meshes), take those
    objects out of the cyclic garbage collector's sweeps: a full collection then walks
    only what was made since, and its pause stays far below a control period."""
    gc.collect()
    gc.freeze()


@contextlib.contextmanager
def realtime(priority: int, what: str) -> Iterator[None]:
    """`go_realtime` for the calling thread inside the block; its own policy after it."""
    before = None
    if hasattr(os, "sched_getscheduler"):
        before = os.sched_getscheduler(0), os.sched_getparam(0)
    raised = go_realtime(priority, what)
    try:
        yield
    finally:
        if raised and before is not None:
            os.sched_setscheduler(0, *before)


class LatenessStats:
    """Wake-up lateness (actual start - deadline) over a sliding window of cycles."""

    def __init__(self, window: int) -> None:
        self._samples: deque[float] = deque(maxlen=window)
        self.overruns = 0
        self.cycles = 0
        self.worst_s = 0.0

    @classmethod
    def of(cls, samples: Sequence[float], overruns: int, cycles: int) -> LatenessStats:
        """Stats holding another runner's figures (a snapshot from another process);
        its worst is that of ``samples``."""
        stats = cls(window=max(1, len(samples)))
        stats._samples.extend(samples)
        stats.overruns, stats.cycles = overruns, cycles
        stats.worst_s = max(samples, default=0.0)
        return stats

    def add(self, lateness_s: float, overrun: bool) -> None:
        self._samples.append(lateness_s)
        self.cycles += 1
        self.overruns += overrun
        self.worst_s = max(self.worst_s, lateness_s)

    def percentile(self, q: float) -> float:
        samples = self.samples()
        return float(np.percentile(samples, q)) if samples else 0.0

    def samples(self) -> list[float]:
        # list() of a deque runs in C without letting another thread in: a copy that the
        # loop thread, appending meanwhile, cannot break (iterating it in Python could).
        return list(self._samples)


class TimedLatenessStats(LatenessStats):
    """Lateness samples of the last ``window_s`` seconds (by the runner's clock), for a
    loop whose wake-ups per second vary; overruns, cycles and worst since the start."""

    def __init__(self, window_s: float) -> None:
        super().__init__(window=1)
        self.window_s = window_s
        self._timed: deque[tuple[float, float]] = deque()

    def add_at(self, now: float, lateness_s: float, overrun: bool) -> None:
        self.add(lateness_s, overrun)
        self._timed.append((now, lateness_s))
        while self._timed and self._timed[0][0] < now - self.window_s:
            self._timed.popleft()

    def samples(self) -> list[float]:
        return [lateness for _, lateness in list(self._timed)]  # a copy first, as above


Scheduled = Callable[[float], float]
"""One wake-up: ``cycle(now)`` returns the absolute time (monotonic) it next must run."""


class ScheduledRunner:
    """Runs ``cycle`` at the deadline it returned last, or earlier when `wake` is called
    (from any thread) with the time the reason for it arose. A wake-up later than the
    earliest due of the two by more than ``tolerance_s`` counts as an overrun; the
    lateness of every wake-up goes into `stats` (a ``window_s`` sliding window)."""

    def __init__(
        self,
        tolerance_s: float,
        clock: Callable[[], float] = time.monotonic,
        window_s: float = 1.0,
        realtime_priority: int = 0,
        wait: Callable[[float], bool] | None = None,
    ) -> None:
        self.tolerance_s = tolerance_s
        self.clock = clock
        self.realtime_priority = realtime_priority
        self.stats = TimedLatenessStats(window_s)
        self.wakeups = 0
        self.cpu_s = 0.0
        """CPU time spent in the cycle (the calling thread's), s."""
        self._stop = threading.Event()
        self._event = threading.Event()
        self._wait = wait or self._event.wait
        self._requested = math.inf
        self._lock = threading.Lock()

    def stop(self) -> None:
        self._stop.set()
        self._event.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def wake(self, since: float) -> None:
        """Run the cycle as soon as possible; ``since``: when the cause arose (the
        lateness of that wake-up is measured from it)."""
        with self._lock:
            self._requested = min(self._requested, since)
        self._event.set()

    def run(self, cycle: Scheduled) -> None:
        go_realtime(self.realtime_priority, "the control loop")
        deadline = self.clock()
        while not self._stop.is_set():
            remaining = deadline - self.clock()
            if remaining > 0 and not self._event.is_set():
                self._wait(remaining)
            self._event.clear()
            with self._lock:
                requested, self._requested = self._requested, math.inf
            now = self.clock()
            due = min(deadline, requested)
            if now < due:
                continue  # woken early by nothing due (a timer's rounding): wait again
            self.record(now, due)
            busy = time.thread_time()
            deadline = cycle(now)
            self.cpu_s += time.thread_time() - busy

    def record(self, now: float, due: float) -> None:
        """One wake-up at ``now`` for something due at ``due``."""
        lateness = max(now - due, 0.0)
        self.wakeups += 1
        self.stats.add_at(now, lateness, lateness > self.tolerance_s)


class FixedRateRunner:
    def __init__(
        self,
        rate_hz: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        window_s: float = 1.0,
        realtime_priority: int = 0,
    ) -> None:
        self.period = 1.0 / rate_hz
        self.realtime_priority = realtime_priority
        self.clock = clock
        self.sleep = sleep
        self.stats = LatenessStats(max(1, round(window_s * rate_hz)))
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def run(self, cycle: Cycle) -> None:
        go_realtime(self.realtime_priority, "the control loop")
        deadline = self.clock()
        while not self._stop.is_set():
            remaining = deadline - self.clock()
            if remaining > 0:
                self.sleep(remaining)
            now = self.clock()
            lateness = now - deadline
            overrun = lateness > self.period
            self.stats.add(max(lateness, 0.0), overrun)
            cycle(now, self.period)
            deadline += self.period
            if overrun:  # skip the deadlines already missed
                deadline += self.period * int(lateness / self.period)
