"""Test doubles shared by the suite."""

from __future__ import annotations


class FakeClock:
    """Seconds that move only when a test moves them (``now``, or `advance`)."""

    def __init__(self, now: float = 100.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> float:
        self.now += seconds
        return self.now
