"""A token bucket, for whatever a client may do at most so often: WebSocket messages, and
the audit rows of callers without a token."""

from __future__ import annotations

import time
from collections.abc import Callable


class MessageBudget:
    """A token bucket: ``rate`` messages a second, with a second's worth in hand, so a
    burst from a page is fine and a flood is not handled at all."""

    def __init__(self, rate: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate, self.clock = rate, clock
        self.tokens, self.last = rate, clock()
        self.over = 0
        """Messages over the budget since it last had room."""

    def take(self) -> bool:
        now = self.clock()
        self.tokens = min(self.rate, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            self.over = 0
            return True
        self.over += 1
        return False

    @property
    def exhausted(self) -> bool:
        """Over the budget for another second's worth of messages: a flood, not a burst."""
        return self.over > self.rate
