"""A strict codec for the UW3 frames, on top of cantools and the DBC.

Signals are in the DBC's units (SI: rad, rad/s, m, s); enumerations travel as ints.
Encoding is strict: an unknown message or signal, a missing signal or a value outside
the DBC's [min, max] raises `EncodeError` naming the message, the signal and the range.
The E2E counter and CRC are filled in here, never by the caller.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Message

from . import DBC_PATH
from .e2e import ProtectedMessage, counter_of, protect
from .errors import EncodeError

E2E_SIGNALS = ("CRC", "AliveCounter")


@dataclass(frozen=True)
class Frame:
    """One decoded frame: its message name, alive counter and signals in SI units."""

    name: str
    counter: int
    signals: Mapping[str, float]
    timestamp: float


@cache
def load_database(path: Path = DBC_PATH) -> Database:
    return cantools.database.load_file(str(path), strict=True)


class Codec:
    """Encodes and decodes UW3 frames; one instance per DBC."""

    def __init__(self, database: Database | None = None) -> None:
        self.db = database or load_database()
        self._by_name = {m.name: m for m in self.db.messages}
        self._by_id = {m.frame_id: m for m in self.db.messages}

    def message(self, name: str) -> Message:
        try:
            return self._by_name[name]
        except KeyError:
            known = ", ".join(sorted(self._by_name))
            raise EncodeError(f"unknown message {name!r}; known: {known}") from None

    def name_of(self, frame_id: int) -> str | None:
        message = self._by_id.get(frame_id)
        return message.name if message else None

    def protected_messages(self, sender: str | None = None) -> dict[int, ProtectedMessage]:
        """What an `E2EReceiver` needs to know about the frames of this DBC (only those
        ``sender`` sends, when given: what a node consumes is what the other one sends)."""
        return {
            m.frame_id: ProtectedMessage(
                m.frame_id, m.name, m.length, data_id_of(m), cycle_time_of(m) is not None
            )
            for m in self.db.messages
            if sender is None or m.senders == [sender]
        }

    def encode(self, name: str, signals: Mapping[str, float], counter: int) -> can.Message:
        """Encode, protect and wrap one frame; raises `EncodeError` on any bad value."""
        message = self.message(name)
        values = {s.name: 0 for s in message.signals if s.name in E2E_SIGNALS}
        values.update(_checked(message, signals))
        data = message.encode(values, strict=False)  # checked once, by `_checked`
        return can.Message(
            arbitration_id=message.frame_id,
            is_extended_id=False,
            data=protect(data, data_id_of(message), counter),
        )

    def decode(self, msg: can.Message) -> Frame:
        """Decode a frame that the E2E receiver has already accepted."""
        message = self._by_id[msg.arbitration_id]
        signals = message.decode(bytes(msg.data), decode_choices=False, scaling=True)
        for key in E2E_SIGNALS:
            signals.pop(key, None)
        return Frame(message.name, counter_of(msg.data), signals, msg.timestamp)

    def out_of_range(self, frame: Frame) -> str | None:
        """Why a decoded frame's values break the DBC's ranges, or None if they don't."""
        message = self._by_name[frame.name]
        for signal in message.signals:
            value = frame.signals.get(signal.name)
            if value is None or signal.name in E2E_SIGNALS:
                continue
            if not _within(signal, value):
                limits = f"[{signal.minimum}, {signal.maximum}]"
                return f"{frame.name}.{signal.name} = {value} outside {limits}"
        return None


def data_id_of(message: Message) -> int:
    return int(message.dbc.attributes["E2EDataID"].value)


def cycle_time_of(message: Message) -> int | None:
    """The cycle time in ms of a cyclic message, None for an event message."""
    return message.cycle_time if message.send_type != "Event" and message.cycle_time else None


def feedback_period_s(database: Database | None = None) -> float:
    """The controller's joint feedback period, s: the DBC's cycle time of UW3_JointPos_A,
    the frame every joint-state reader waits for."""
    return _period_s("UW3_JointPos_A", database)


def slow_period_s(database: Database | None = None) -> float:
    """The controller's slow frames' period (heartbeat, rx errors), s, from the DBC."""
    return _period_s("UW3_Heartbeat", database)


def _period_s(name: str, database: Database | None) -> float:
    cycle = cycle_time_of((database or load_database()).get_message_by_name(name))
    if cycle is None:
        raise ValueError(f"the DBC gives {name} no cycle time (GenMsgCycleTime)")
    return cycle / 1000.0


def _within(signal, value: float) -> bool:
    # Half a scale step of slack: the DBC writes limits rounded to a few digits.
    slack = abs(signal.scale) / 2
    low = signal.minimum if signal.minimum is not None else -math.inf
    high = signal.maximum if signal.maximum is not None else math.inf
    return low - slack <= value <= high + slack


def _checked(message: Message, signals: Mapping[str, float]) -> dict[str, float]:
    known = {s.name: s for s in message.signals if s.name not in E2E_SIGNALS}
    unknown = set(signals) - set(known)
    if unknown:
        raise EncodeError(
            f"{message.name}: unknown signal(s) {sorted(unknown)}; allowed: {sorted(known)}"
        )
    missing = set(known) - set(signals)
    if missing:
        raise EncodeError(f"{message.name}: missing signal(s) {sorted(missing)}")
    checked = {}
    for name, value in signals.items():
        signal = known[name]
        if not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise EncodeError(
                f"{message.name}.{name}: {value!r} is not a finite number; allowed: "
                f"[{signal.minimum}, {signal.maximum}]{f' {signal.unit}' if signal.unit else ''}"
            )
        if not _within(signal, value):
            unit = f" {signal.unit}" if signal.unit else ""
            raise EncodeError(
                f"{message.name}.{name} = {value}{unit} is outside the allowed range "
                f"[{signal.minimum}, {signal.maximum}]{unit}"
            )
        # Within the slack, the value is the limit: rounded, it cannot pass the signal's width.
        checked[name] = min(max(value, signal.minimum), signal.maximum)
    return checked
