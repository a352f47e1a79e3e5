"""The fixed-rate runner shared by both CAN nodes: it only keeps time.

Deadlines are absolute (start + k * period on the monotonic clock), so lateness does not
accumulate; a cycle that starts more than one period late counts as an overrun and the
missed deadlines are skipped rather than run back to back.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator

import numpy as np

log = logging.getLogger(__name__)

Cycle = Callable[[float, float], None]
"""One loop iteration: ``cycle(now, period)`` with ``now`` on the monotonic clock."""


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

    def add(self, lateness_s: float, overrun: bool) -> None:
        self._samples.append(lateness_s)
        self.cycles += 1
        self.overruns += overrun
        self.worst_s = max(self.worst_s, lateness_s)

    def percentile(self, q: float) -> float:
        return float(np.percentile(self._samples, q)) if self._samples else 0.0

    def samples(self) -> list[float]:
        return list(self._samples)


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
