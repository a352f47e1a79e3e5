"""Ending a program on SIGINT or SIGTERM without a lock in the signal handler.

Python runs a handler in the main thread between two bytecodes, also while that thread is
inside `threading.Event.wait` or `.set`, holding the event's lock. A handler that sets an
event then waits for that lock forever. A process sent SIGTERM twice in quick succession
(its launcher's death signal and a group-wide SIGTERM) hung this way and never ended. So
the handler only records which signal came, and the main thread polls that.
"""

from __future__ import annotations

import signal
import time

POLL_S = 0.1
"""How soon the main thread notices a signal, s."""


class StopSignals:
    """Installs handlers for SIGINT and SIGTERM that note the signal; `wait` for it."""

    def __init__(self, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.received: int | None = None
        for sig in signals:
            signal.signal(sig, self._note)

    def _note(self, signum: int, _frame: object) -> None:
        self.received = signum  # a plain assignment: no lock, safe at any bytecode

    @property
    def stopped(self) -> bool:
        return self.received is not None

    def wait(self, timeout: float | None = None) -> bool:
        """True once a signal has come; False after ``timeout`` s without one."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.received is None:
            left = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            if left <= 0:
                return False
            time.sleep(left)
        return True
