"""The fixed-rate runner shared by both CAN nodes: it only keeps time.

Deadlines are absolute (start + k * period on the monotonic clock), so lateness does not
accumulate; a cycle that starts more than one period late counts as an overrun and the
missed deadlines are skipped rather than run back to back.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

log = logging.getLogger(__name__)

Cycle = Callable[[float, float], None]
"""One loop iteration: ``cycle(now, period)`` with ``now`` on the monotonic clock."""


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

    def _go_realtime(self) -> None:
        """SCHED_FIFO for the calling thread, where the OS allows it (root, or
        CAP_SYS_NICE, or an rtprio limit); else carry on at normal priority."""
        if self.realtime_priority <= 0 or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.realtime_priority))
        except (PermissionError, OSError) as exc:
            log.warning("no real-time priority for the control loop (%s); timing may jitter", exc)

    def run(self, cycle: Cycle) -> None:
        self._go_realtime()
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
