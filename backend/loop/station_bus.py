"""The station's own CAN connection, for stops that must not wait on the loop process."""

from __future__ import annotations

import contextlib
import threading

import can

from protocol.can_errors import send_refusal
from protocol.client import Transmitter
from protocol.messages import EStop, EStopSource
from protocol.resilient_bus import BusDown

DRAIN_S = 0.02
RECEIVE_NOTHING = [{"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF, "extended": True}]
"""Receive filters that pass no frame of this protocol (only an extended 0x1FFFFFFF): the
station only sends. Applied where the frames are queued (the bus server for `remote`, the
kernel for `socketcan`), so the bus does not copy every feedback frame to the station."""


class StationBus:
    """The station's own CAN connection: it sends e-stops and reads nothing. Opened with
    `RECEIVE_NOTHING`; whatever an interface delivers despite it is drained, so the bus
    never queues frames for it."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.tx = Transmitter(bus)
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._drain, name="station-can", daemon=True)
        self._thread.start()

    def estop(self) -> None:
        """`BusDown` when it cannot go: the link is down, or the bus refuses frames
        (bus-off, the interface down), which for a stop comes to the same."""
        with self._lock:
            try:
                self.tx.send(EStop(EStopSource.BACKEND))
            except can.CanOperationError as exc:
                if isinstance(exc, BusDown) or (name := send_refusal(exc)) is None:
                    raise
                raise BusDown(f"the CAN bus refuses frames ({name}: bus-off or down)") from exc

    def _drain(self) -> None:
        while not self._closing.wait(DRAIN_S):
            with contextlib.suppress(Exception), self._lock:
                while self.bus.recv(0.0) is not None:
                    pass

    def close(self) -> None:
        self._closing.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()
