"""The frames the controller receives, decoded and range-checked for the price of a few
hundred a second (`FrameDecoder`).

`Codec.decode` unpacks through cantools' generic bit formats (reversing the payload,
building two dicts, then scaling each signal), and `Codec.out_of_range` looks every
signal's limits up again: together a sizeable share of the loop's work at 200 commands a
second. Every UW3 command signal is a little-endian integer, so `FrameDecoder` reads a
frame as one integer and takes each signal's raw value out with a shift and a mask
(sign-extended where signed), scaled by cantools' own conversion; the range check
compares against limits widened by the codec's slack once, up front. A message it cannot
read that way (a float or big-endian signal, a multiplexer) goes through the codec, and
so does the reason for a value out of range. Tests check both paths agree.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import can
from cantools.database.can import Message

from protocol.codec import E2E_SIGNALS, Codec, Frame
from protocol.e2e import counter_of


@dataclass(frozen=True)
class _Field:
    name: str
    start: int
    mask: int
    sign_bit: int
    """The raw value's sign bit (0: unsigned)."""
    to_scaled: Callable[[int, bool], float]
    low: float
    high: float
    """The DBC's limits widened by the codec's half-step slack."""

    @classmethod
    def of(cls, signal) -> _Field:
        slack = abs(signal.scale) / 2
        low = -math.inf if signal.minimum is None else signal.minimum
        high = math.inf if signal.maximum is None else signal.maximum
        return cls(
            signal.name,
            signal.start,
            (1 << signal.length) - 1,
            1 << (signal.length - 1) if signal.is_signed else 0,
            signal.conversion.raw_to_scaled,
            low - slack,
            high + slack,
        )


def _readable(message: Message) -> bool:
    return not message.is_multiplexed() and all(
        s.byte_order == "little_endian" and not s.is_float for s in message.signals
    )


class FrameDecoder:
    """`Codec.decode` and `Codec.out_of_range`, value for value, for accepted frames."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        readable = [m for m in codec.db.messages if _readable(m)]
        self._fields = {
            m.name: tuple(_Field.of(s) for s in m.signals if s.name not in E2E_SIGNALS)
            for m in readable
        }
        self._names = {m.frame_id: m.name for m in readable}

    def decode(self, msg: can.Message) -> Frame:
        """Decode a frame that the E2E receiver has already accepted (its length right)."""
        name = self._names.get(msg.arbitration_id)
        if name is None:
            return self.codec.decode(msg)
        word = int.from_bytes(msg.data, "little")
        signals = {}
        for f in self._fields[name]:
            raw = (word >> f.start) & f.mask
            if raw & f.sign_bit:
                raw -= f.mask + 1
            signals[f.name] = f.to_scaled(raw, False)
        return Frame(name, counter_of(msg.data), signals, msg.timestamp)

    def out_of_range(self, frame: Frame) -> str | None:
        """Why a decoded frame's values break the DBC's ranges, or None if they don't."""
        fields = self._fields.get(frame.name)
        if fields is None:
            return self.codec.out_of_range(frame)
        signals = frame.signals
        for f in fields:
            value = signals.get(f.name)
            if value is not None and not f.low <= value <= f.high:
                return self.codec.out_of_range(frame)  # it says which, and why
        return None
