"""The fixed-rate runner shared by both CAN nodes: it only keeps time.

Deadlines are absolute (start + k * period on the monotonic clock), so lateness does not
accumulate; a cycle that starts more than one period late counts as an overrun and the
missed deadlines are skipped rather than run back to back.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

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
    ) -> None:
        self.period = 1.0 / rate_hz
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
