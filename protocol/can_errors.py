"""The CAN controller's error state: SocketCAN error frames, python-can's ``bus.state``
and refused sends, folded into one state word (ERROR-ACTIVE, ERROR-WARNING,
ERROR-PASSIVE, BUS-OFF) and an error-frame count.

A SocketCAN socket with error reporting (python-can's ``socketcan`` interface turns it
on) delivers the kernel's error frames among the data frames, as
``can.Message(is_error_frame=True)``: the error class in ``arbitration_id`` (CAN_ERR_FLAG
stripped) and the details in the eight data bytes, laid out as linux/can/error.h says.
The loopback bus server sends the same frames when it is told to fail (rig/bus_relay.py).

ISO 11898-1's fault confinement: a node counts its transmit and receive errors; at 96 it
warns, above 127 it is error-passive (it still sends and receives, but signals errors
only passively and waits before sending again), above 255 transmit errors it is bus-off
(it takes no part in the bus at all) until it is restarted (``restart-ms``, or by hand).
"""

from __future__ import annotations

import enum
import errno
from dataclasses import dataclass

import can

# Error classes (linux/can/error.h), in can_id beside CAN_ERR_FLAG.
ERR_TX_TIMEOUT = 0x001
ERR_LOSTARB = 0x002
ERR_CRTL = 0x004  # controller problem, in data[1]
ERR_PROT = 0x008  # protocol violation, type in data[2], location in data[3]
ERR_TRX = 0x010  # transceiver status, in data[4]
ERR_ACK = 0x020  # no acknowledgement on transmission
ERR_BUSOFF = 0x040
ERR_BUSERROR = 0x080
ERR_RESTARTED = 0x100  # the controller was restarted (after bus-off)
ERR_CNT = 0x200  # the error counters are in data[6] (tx) and data[7] (rx)
ERR_DLC = 8

# data[1] with ERR_CRTL.
CRTL_RX_OVERFLOW = 0x01
CRTL_TX_OVERFLOW = 0x02
CRTL_RX_WARNING = 0x04
CRTL_TX_WARNING = 0x08
CRTL_RX_PASSIVE = 0x10
CRTL_TX_PASSIVE = 0x20
CRTL_ACTIVE = 0x40  # back to error-active

# data[2] with ERR_PROT.
PROT_BIT = 0x01
PROT_FORM = 0x02
PROT_STUFF = 0x04
PROT_BIT0 = 0x08
PROT_BIT1 = 0x10
PROT_OVERLOAD = 0x20
PROT_ACTIVE = 0x40
PROT_TX = 0x80

CLASS_NAMES = {
    ERR_TX_TIMEOUT: "tx timeout",
    ERR_LOSTARB: "arbitration lost",
    ERR_CRTL: "controller problem",
    ERR_PROT: "protocol violation",
    ERR_TRX: "transceiver problem",
    ERR_ACK: "no ack",
    ERR_BUSOFF: "bus-off",
    ERR_BUSERROR: "bus error",
    ERR_RESTARTED: "restarted",
}
CRTL_NAMES = {
    CRTL_RX_OVERFLOW: "rx overflow",
    CRTL_TX_OVERFLOW: "tx overflow",
    CRTL_RX_WARNING: "rx error warning",
    CRTL_TX_WARNING: "tx error warning",
    CRTL_RX_PASSIVE: "rx error passive",
    CRTL_TX_PASSIVE: "tx error passive",
    CRTL_ACTIVE: "back to error active",
}
PROT_NAMES = {
    PROT_BIT: "bit",
    PROT_FORM: "form",
    PROT_STUFF: "stuff",
    PROT_BIT0: "cannot send dominant",
    PROT_BIT1: "cannot send recessive",
    PROT_OVERLOAD: "overload",
    PROT_ACTIVE: "active error flag",
    PROT_TX: "on transmission",
}

SEND_REFUSALS = {errno.ENOBUFS: "ENOBUFS", errno.ENETDOWN: "ENETDOWN"}
"""How a SocketCAN write fails when nothing leaves the node: the transmit queue full
(bus-off without a restart, or no other node acknowledging), or the interface down."""


class ErrorState(enum.Enum):
    """The CAN controller's fault-confinement state, as ``ip -details link`` names it."""

    ERROR_ACTIVE = "ERROR-ACTIVE"
    ERROR_WARNING = "ERROR-WARNING"
    ERROR_PASSIVE = "ERROR-PASSIVE"
    BUS_OFF = "BUS-OFF"

    @property
    def rank(self) -> int:
        return list(ErrorState).index(self)

    @property
    def faulted(self) -> bool:
        """Worse than a warning: the arm is stopped for it (docs/control-loop.md)."""
        return self.rank >= ErrorState.ERROR_PASSIVE.rank


def _bits(value: int, names: dict[int, str]) -> list[str]:
    return [name for bit, name in names.items() if value & bit]


@dataclass(frozen=True)
class ErrorFrame:
    """One decoded error frame."""

    classes: int
    """The error class bits (ERR_*)."""
    data: bytes
    state: ErrorState | None
    """The state the frame announces, or None (a bus error, a lost arbitration ...)."""
    tx_errors: int | None
    rx_errors: int | None
    """The error counters, where the frame carries them (ERR_CNT)."""

    def describe(self) -> str:
        parts = _bits(self.classes, CLASS_NAMES)
        if self.classes & ERR_CRTL and (crtl := _bits(self.data[1], CRTL_NAMES)):
            parts.append(", ".join(crtl))
        if self.classes & ERR_PROT and (prot := _bits(self.data[2], PROT_NAMES)):
            parts.append("protocol: " + ", ".join(prot))
        if self.tx_errors is not None:
            parts.append(f"tx errors {self.tx_errors}, rx errors {self.rx_errors}")
        return "; ".join(parts) or f"error class 0x{self.classes:03x}"


def decode_error_frame(msg: can.Message) -> ErrorFrame:
    """An error frame as linux/can/error.h lays it out; ValueError for any other frame."""
    if not msg.is_error_frame:
        raise ValueError("not an error frame")
    classes = msg.arbitration_id & 0x1FFFFFFF
    data = bytes(msg.data).ljust(ERR_DLC, b"\0")[:ERR_DLC]
    state = None
    if classes & ERR_BUSOFF:
        state = ErrorState.BUS_OFF
    elif classes & ERR_CRTL and data[1] & (CRTL_RX_PASSIVE | CRTL_TX_PASSIVE):
        state = ErrorState.ERROR_PASSIVE
    elif classes & ERR_CRTL and data[1] & (CRTL_RX_WARNING | CRTL_TX_WARNING):
        state = ErrorState.ERROR_WARNING
    elif classes & ERR_RESTARTED or (classes & ERR_CRTL and data[1] & CRTL_ACTIVE):
        state = ErrorState.ERROR_ACTIVE
    counted = bool(classes & ERR_CNT)
    return ErrorFrame(
        classes, data, state, data[6] if counted else None, data[7] if counted else None
    )


def error_frame(classes: int, data: bytes = b"", timestamp: float = 0.0) -> can.Message:
    """An error frame as the kernel sends it: eight data bytes, the class as its ID."""
    return can.Message(
        timestamp=timestamp,
        arbitration_id=classes,
        is_extended_id=False,
        is_error_frame=True,
        dlc=ERR_DLC,
        data=bytes(data).ljust(ERR_DLC, b"\0"),
    )


def interface_state(state: can.BusState) -> ErrorState:
    """python-can's ``bus.state`` where an interface implements it: ERROR is bus-off (or
    a bus coupling error), PASSIVE error-passive (some interfaces use it for listen-only,
    which for a node that must send is as bad), ACTIVE the rest."""
    return {
        can.BusState.ERROR: ErrorState.BUS_OFF,
        can.BusState.PASSIVE: ErrorState.ERROR_PASSIVE,
    }.get(state, ErrorState.ERROR_ACTIVE)


def send_refusal(exc: BaseException) -> str | None:
    """The errno's name when a send failed because nothing leaves the node, else None
    (python-can's `CanOperationError` carries the errno as its ``error_code``)."""
    code = getattr(exc, "error_code", None)
    if code is None and isinstance(exc, OSError):
        code = exc.errno
    return SEND_REFUSALS.get(code) if isinstance(code, int) else None


@dataclass(frozen=True)
class BusReport:
    """The error state at one instant, as the backend's state shows it."""

    state: ErrorState
    error_frames: int
    """Error frames received since start."""
    detail: str | None
    """The newest error frame or refusal, described."""
    tx_errors: int | None = None
    rx_errors: int | None = None

    def pack(self) -> tuple:
        return (self.state.value, self.error_frames, self.detail, self.tx_errors, self.rx_errors)

    @classmethod
    def unpack(cls, packed: tuple | None) -> BusReport | None:
        if packed is None:
            return None
        state, *rest = packed
        return cls(ErrorState(state), *rest)


ACTIVE = BusReport(ErrorState.ERROR_ACTIVE, 0, None)


class BusHealth:
    """The node's error state from everything that tells of it: error frames (the newest
    one that names a state wins), the interface's ``bus.state``, and a send the interface
    refused (bus-off until a send goes again). The worst of the three is the state."""

    def __init__(self) -> None:
        self.frame_state = ErrorState.ERROR_ACTIVE
        self.interface_state = ErrorState.ERROR_ACTIVE
        self.refused: str | None = None
        self.error_frames = 0
        self.detail: str | None = None
        self.tx_errors: int | None = None
        self.rx_errors: int | None = None
        self.worsened = 0
        """How often the state has become worse and at least ERROR-PASSIVE."""
        self.worst_entered = ErrorState.ERROR_ACTIVE
        """The state it became the last time it worsened so."""
        self._was = ErrorState.ERROR_ACTIVE

    @property
    def state(self) -> ErrorState:
        states = [self.frame_state, self.interface_state]
        if self.refused is not None:
            states.append(ErrorState.BUS_OFF)
        return max(states, key=lambda s: s.rank)

    def on_error_frame(self, msg: can.Message) -> ErrorFrame:
        frame = decode_error_frame(msg)
        self.error_frames += 1
        self.detail = frame.describe()
        if frame.tx_errors is not None:
            self.tx_errors, self.rx_errors = frame.tx_errors, frame.rx_errors
        if frame.state is not None:
            self.frame_state = frame.state
            if frame.state == ErrorState.ERROR_ACTIVE and frame.tx_errors is None:
                self.tx_errors = self.rx_errors = None  # restarted: counters from zero
        self._changed()
        return frame

    def on_interface_state(self, state: can.BusState) -> None:
        self.interface_state = interface_state(state)
        self._changed()

    def on_send_error(self, exc: BaseException) -> bool:
        """True when ``exc`` is the interface refusing to send (bus-off, interface down)."""
        name = send_refusal(exc)
        if name is None:
            return False
        if self.refused is None:
            self.detail = f"send refused: {exc} ({name})"
        self.refused = name
        self._changed()
        return True

    def on_sent(self) -> None:
        if self.refused is not None:
            self.refused = None
            self._changed()

    def _changed(self) -> None:
        state = self.state
        if state.faulted and state.rank > self._was.rank:
            self.worsened += 1
            self.worst_entered = state
        self._was = state

    def report(self) -> BusReport:
        return BusReport(self.state, self.error_frames, self.detail, self.tx_errors, self.rx_errors)
