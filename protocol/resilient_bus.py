"""A CAN bus that outlives its connection: when the link to the bus breaks (the bus
server was restarted, a USB adapter was replugged), it reconnects with backoff instead of
failing every call of every cycle.

While the link is down nothing is received, and a send raises `BusDown` at once (a frame
that cannot go is a lost frame: the controller's watchdog and the backend's stale-feedback
check are what make that safe, exactly as for any other loss). Nothing is replayed after
the link comes back, and nothing resumes: the controller has stopped on its watchdog and
the backend has latched stale feedback, both cleared only by the operator's Enable.

A send the interface refuses because nothing can leave the node (SocketCAN's ENOBUFS
while the controller is bus-off, ENETDOWN while the interface is down) is not a broken
link: reopening the socket would not help, so it is raised as it came, for the caller to
read as the bus's state (protocol/can_errors.py).

The log says it once when the link goes, then every `STILL_DOWN_LOG_S` while it stays
down, and once when it is back: a few lines, not one per cycle.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import can

from .can_errors import send_refusal

log = logging.getLogger("uw3hil.bus")

FIRST_RETRY_S = 0.1
MAX_RETRY_S = 2.0
STILL_DOWN_LOG_S = 10.0


class BusDown(can.CanOperationError):
    """The bus's link is down; it is being reconnected."""


class ResilientBus(can.BusABC):
    """``opener`` opens the real bus (the first open's errors are the caller's); later
    ones are retried with backoff from whichever thread next uses the bus."""

    def __init__(
        self,
        opener: Callable[[], can.BusABC],
        name: str,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._opener, self._name, self._clock = opener, name, clock
        self._bus: can.BusABC | None = opener()
        self._lock = threading.Lock()
        self._down_since: float | None = None
        self._retry_at = 0.0
        self._retry_s = FIRST_RETRY_S
        self._logged_at = 0.0
        self.losses = 0
        """How often the link has gone down."""
        super().__init__(channel=name)

    @property
    def up(self) -> bool:
        return self._bus is not None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        bus = self._usable()
        if bus is None:
            # Down: wait as a receive would (a reader's loop must not spin), then nothing.
            time.sleep(min(timeout if timeout is not None else FIRST_RETRY_S, FIRST_RETRY_S))
            return None, True
        try:
            # The real bus applies its own filters; nothing is left to filter here.
            return bus.recv(timeout), True
        except Exception as exc:  # every way a link breaks means the same here
            self._lost(bus, exc)
            return None, True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        bus = self._usable()
        if bus is None:
            raise BusDown(f"the CAN link ({self._name}) is down; reconnecting")
        try:
            bus.send(msg, timeout)
        except Exception as exc:
            if send_refusal(exc) is not None:
                raise  # the link is there; the bus takes nothing (bus-off, down)
            self._lost(bus, exc)
            raise BusDown(f"the CAN link ({self._name}) broke: {exc}") from exc

    @property
    def state(self) -> can.BusState:
        """The connected interface's ``state`` (ACTIVE while the link is down: that is
        told apart as `BusDown`)."""
        bus = self._bus
        return can.BusState.ACTIVE if bus is None else bus.state

    def shutdown(self) -> None:
        with self._lock:
            bus, self._bus = self._bus, None
        if bus is not None:
            _close(bus)
        super().shutdown()

    # -- the link ---------------------------------------------------------------------
    def _usable(self) -> can.BusABC | None:
        bus = self._bus
        if bus is not None or self._clock() < self._retry_at:
            return bus
        return self._reconnect()

    def _reconnect(self) -> can.BusABC | None:
        with self._lock:
            if self._bus is not None or self._down_since is None:
                return self._bus
            now = self._clock()
            if now < self._retry_at:
                return None
            try:
                self._bus = self._opener()
            except Exception as exc:
                self._retry_s = min(2 * self._retry_s, MAX_RETRY_S)
                self._retry_at = now + self._retry_s
                if now - self._logged_at >= STILL_DOWN_LOG_S:
                    self._logged_at = now
                    down = now - self._down_since
                    log.warning("CAN link %s still down after %.0f s: %s", self._name, down, exc)
                return None
            log.warning("CAN link %s back after %.1f s", self._name, now - self._down_since)
            self._down_since = None
            self._retry_s = FIRST_RETRY_S
            return self._bus

    def _lost(self, bus: can.BusABC, exc: Exception) -> None:
        with self._lock:
            if self._bus is not bus:
                return  # another thread saw it first
            self._bus = None
            now = self._clock()
            self._down_since = self._logged_at = now
            self._retry_at = now + FIRST_RETRY_S
            self._retry_s = FIRST_RETRY_S
            self.losses += 1
        log.error("CAN link %s lost (%s): reconnecting", self._name, exc)
        _close(bus)


def _close(bus: can.BusABC) -> None:
    try:
        bus.shutdown()
    except Exception:  # a broken link may fail to close; it is gone all the same
        # Marked shut down, so that its finalizer does not try (and fail) again.
        can.BusABC.shutdown(bus)
