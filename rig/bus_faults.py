"""The loopback bus failing on purpose: ERROR-PASSIVE or BUS-OFF for a while, as a real
SocketCAN bus with error reporting (``berr-reporting on``) shows it to its sockets.

A client of the bus server (it brought the bus token, like every client) asks for a
fault with a ``bus_fault`` event on its connection (`inject`; ``uw3hil can bus-fault``).
The relay then sends every client the kernel's error frames (linux/can/error.h), whatever
its receive filters (SocketCAN's error mask is apart from them):

- error-passive: tx-error-warning (counter 96), tx-error-passive (128), then a bus error
  every `BUS_ERROR_PERIOD_S` while it lasts (frames still pass), then back to error-active;
- bus-off: warning, passive, bus-off; every frame is dropped while it lasts (the
  controller takes no part in the bus); then restarted (as ``restart-ms`` does), which
  is error-active again.

The whole bus fails, every node alike: the emulated controller's feedback stops too.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import can

from protocol import can_errors as ce
from protocol.bus import open_bus

EVENT = "bus_fault"
MAX_DURATION_S = 60.0
BUS_ERROR_PERIOD_S = 0.05
REPLY_TIMEOUT_S = 5.0
WARNING_COUNT, PASSIVE_COUNT, ACTIVE_COUNT = 96, 128, 0
RECEIVE_NOTHING = [{"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF, "extended": True}]


class Kind(enum.StrEnum):
    ERROR_PASSIVE = "error-passive"
    BUS_OFF = "bus-off"


def _counted(crtl: int, tx: int) -> can.Message:
    return ce.error_frame(ce.ERR_CRTL | ce.ERR_CNT, bytes([0, crtl, 0, 0, 0, 0, tx, 0]))


def _bus_error(tx: int) -> can.Message:
    # A transmitter that cannot send a dominant bit, in the data field (berr-reporting).
    data = bytes([0, 0, ce.PROT_BIT0 | ce.PROT_TX, 0x0A, 0, 0, tx, 0])
    return ce.error_frame(ce.ERR_PROT | ce.ERR_BUSERROR | ce.ERR_CNT, data)


@dataclass
class BusFault:
    """One fault from ``start`` to ``end`` (monotonic s); `due` gives the error frames
    whose time has come, `dropping` whether frames are lost now."""

    kind: Kind
    start: float
    end: float
    _next_bus_error: float = 0.0
    _began: bool = False
    _ended: bool = False

    @property
    def over(self) -> bool:
        return self._ended

    def dropping(self, now: float) -> bool:
        return self.kind == Kind.BUS_OFF and self._began and not self._ended

    def due(self, now: float) -> list[can.Message]:
        out: list[can.Message] = []
        if not self._began:
            self._began = True
            self._next_bus_error = now + BUS_ERROR_PERIOD_S
            out += [
                _counted(ce.CRTL_TX_WARNING, WARNING_COUNT),
                _counted(ce.CRTL_TX_PASSIVE, PASSIVE_COUNT),
            ]
            if self.kind == Kind.BUS_OFF:
                out.append(ce.error_frame(ce.ERR_BUSOFF))
        if self.kind == Kind.ERROR_PASSIVE and not self._ended:
            # Every bus error due by now (and before the end), however late the relay is.
            while self._next_bus_error <= min(now, self.end):
                self._next_bus_error += BUS_ERROR_PERIOD_S
                out.append(_bus_error(PASSIVE_COUNT))
        if now >= self.end and not self._ended:
            self._ended = True
            if self.kind == Kind.BUS_OFF:
                out.append(ce.error_frame(ce.ERR_RESTARTED))
            else:
                out.append(_counted(ce.CRTL_ACTIVE, ACTIVE_COUNT))
        return out

    def next_at(self) -> float:
        """When `due` next has something (monotonic s)."""
        if self._ended:
            return float("inf")
        if self.kind == Kind.ERROR_PASSIVE:
            return min(self.end, self._next_bus_error)
        return self.end


def parse_request(payload: object, now: float) -> BusFault:
    """A ``bus_fault`` event's payload, ``{"state": KIND, "duration_s": S}``; ValueError
    saying what is allowed."""
    if not isinstance(payload, dict):
        raise ValueError("a bus_fault payload is {state, duration_s}")
    try:
        kind = Kind(payload.get("state"))
    except ValueError:
        raise ValueError(
            f"bus_fault state {payload.get('state')!r}: one of {', '.join(k.value for k in Kind)}"
        ) from None
    duration = payload.get("duration_s")
    if not isinstance(duration, int | float) or not 0 < duration <= MAX_DURATION_S:
        raise ValueError(f"bus_fault duration_s {duration!r}: a number in (0, {MAX_DURATION_S:g}]")
    return BusFault(kind, now, now + float(duration))


def inject(kind: str, duration_s: float, channel: str | None = None) -> dict:
    """Ask the bus server at ``channel`` (python-can-remote's ``ws://...``; the rig's
    default if None) to fail for ``duration_s``; its answer, or RuntimeError saying why
    it refused or did not answer."""
    bus = open_bus("remote", channel, can_filters=RECEIVE_NOTHING)
    try:
        protocol = bus.remote_protocol  # python-can-remote's event channel of the bus
        protocol.send(EVENT, {"state": kind, "duration_s": duration_s})
        while True:
            event = protocol.recv(REPLY_TIMEOUT_S)  # frames come too: skip them
            if event is None:
                raise RuntimeError("the bus server did not answer the bus_fault request")
            if isinstance(event, dict) and event.get("type") == EVENT:
                return event["payload"]
    except can.CanError as exc:  # python-can-remote raises the server's error events
        raise RuntimeError(f"the bus server refused: {exc}") from None
    finally:
        bus.shutdown()
