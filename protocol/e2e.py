"""End-to-end protection of every UW3 frame (AUTOSAR E2E profile 2 style).

Layout, for a frame of n >= 2 bytes:
  byte 0         CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xor-out 0xFF) over bytes 1 .. n-1
                 followed by one byte, the message's data ID (DBC attribute ``E2EDataID``);
  byte 1 bits 0-3  alive counter, +1 (mod 16) for every new frame of that ID.

The receiver accepts a frame whose counter advanced by 1 .. ``max_delta`` (mod 16) from
the last *accepted* frame of its ID (a gap counts as lost frames); a counter that did
not advance is a repeat, any other step is out of sequence. Both are rejected and leave
the reference where it was, so no replayed frame can move it. The first valid frame of
an ID starts its sequence; so does the next frame of a *cyclic* ID after ``resync_s`` of
silence (a command stream that stopped that long has tripped the watchdog anyway) and
after `restart_streams` (the controller calls it on an accepted ENABLE). A sender that
restarts within that time is accepted again once its counter comes round into the
window (at most 16 frames). Event frames never resync by time: a sender reads the
controller's echo of its last accepted counter and continues from there.

Supervision (as AUTOSAR's E2E state machine does it): a single rejected frame is a
glitch, a stream that keeps breaking sequence is not. Two senders on one cyclic ID (a
replay, a gateway that duplicates or re-orders) interleave their counters, so every other
frame is a repeat or out of sequence while the rest pass. `stream_broken` tells when more
than ``max_window_errors`` of the last ``window`` frames of a cyclic ID with a good CRC
broke sequence; the controller then stops trusting the stream.

A 4-bit counter cannot tell a frame 13 .. 15 frames old from one 1 .. 3 ahead: this
scheme detects repeated, lost and stale frames of a faulty sender or gateway, and a
second sender on a live stream within a few frames; it is not a defence against a
deliberate attacker on the bus.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass, field

import can

COUNTER_MODULO = 16


def _crc8_table(poly: int = 0x2F) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8(payload: bytes | bytearray, data_id: int) -> int:
    """The CRC of a protected payload (byte 0 is ignored, it is where the CRC goes):
    CRC-8/AUTOSAR (poly 0x2F, init and xor-out 0xFF) over ``payload[1:]`` followed by
    ``data_id``, from a table (both nodes check or compute it for every frame)."""
    if len(payload) < 2:
        raise ValueError("an E2E-protected frame needs at least 2 bytes")
    crc = 0xFF
    for byte in payload[1:]:
        crc = _CRC8[crc ^ byte]
    return _CRC8[crc ^ data_id] ^ 0xFF


def protect(payload: bytes | bytearray, data_id: int, counter: int) -> bytes:
    """Write the alive counter and then the CRC into an encoded payload."""
    out = bytearray(payload)
    out[1] = (out[1] & 0xF0) | (counter % COUNTER_MODULO)
    out[0] = crc8(out, data_id)
    return bytes(out)


def counter_of(payload: bytes | bytearray) -> int:
    return payload[1] & 0x0F


def is_classic_data(msg: can.Message) -> bool:
    """A classic CAN data frame with an 11-bit ID: the only kind the protocol uses."""
    return not (msg.is_extended_id or msg.is_remote_frame or msg.is_fd or msg.is_error_frame)


class Verdict(enum.Enum):
    """What the receiver made of one frame; only OK and LOST frames may be applied."""

    OK = "ok"
    LOST = "ok, after lost frames"
    UNKNOWN_ID = "unknown id"
    LENGTH = "wrong length"
    CRC = "bad crc"
    REPEATED = "repeated counter"
    SEQUENCE = "out-of-sequence counter"

    @property
    def accepted(self) -> bool:
        return self in (Verdict.OK, Verdict.LOST)


@dataclass(frozen=True)
class ProtectedMessage:
    """What the receiver must know about one frame ID."""

    frame_id: int
    name: str
    length: int
    data_id: int
    cyclic: bool


@dataclass
class _Sequence:
    last_counter: int | None = None
    last_time: float = float("-inf")
    taken_over: tuple[int | None, float] = (None, float("-inf"))
    """(counter, time) before the last accepted frame: what `take_back` restores."""
    broke: deque[bool] | None = None
    """Cyclic IDs only: whether each of the last ``window`` frames with a good CRC broke
    sequence, newest last."""


@dataclass
class E2EReceiver:
    """Checks frames in arrival order. Not thread-safe: feed it from one thread."""

    messages: dict[int, ProtectedMessage]
    max_delta: int = 3
    resync_s: float = 1.0
    window: int = 10
    max_window_errors: int = 2
    counts: dict[Verdict, int] = field(default_factory=lambda: dict.fromkeys(Verdict, 0))
    _sequences: dict[int, _Sequence] = field(default_factory=dict)

    def check(self, frame_id: int, data: bytes | bytearray, now: float) -> Verdict:
        verdict = self._verdict(frame_id, data, now)
        self.counts[verdict] += 1
        seq = self._sequences.get(frame_id)
        supervised = seq is not None and seq.broke is not None
        if supervised and verdict not in (Verdict.CRC, Verdict.LENGTH):
            seq.broke.append(verdict in (Verdict.REPEATED, Verdict.SEQUENCE))
        return verdict

    def stream_broken(self, frame_id: int) -> bool:
        """More than ``max_window_errors`` of the last ``window`` frames of this cyclic ID
        were repeats or out of sequence."""
        seq = self._sequences.get(frame_id)
        broke = seq.broke if seq is not None else None
        return broke is not None and sum(broke) > self.max_window_errors

    def _verdict(self, frame_id: int, data: bytes | bytearray, now: float) -> Verdict:
        spec = self.messages.get(frame_id)
        if spec is None:
            return Verdict.UNKNOWN_ID
        if len(data) != spec.length:
            return Verdict.LENGTH
        if crc8(data, spec.data_id) != data[0]:
            return Verdict.CRC
        seq = self._sequences.get(frame_id)
        if seq is None:
            window = deque(maxlen=self.window) if spec.cyclic else None
            seq = self._sequences[frame_id] = _Sequence(broke=window)
        counter = counter_of(data)
        fresh = seq.last_counter is None or (spec.cyclic and now - seq.last_time > self.resync_s)
        delta = 1 if fresh else (counter - seq.last_counter) % COUNTER_MODULO
        if delta == 0:
            return Verdict.REPEATED
        if delta > self.max_delta:
            return Verdict.SEQUENCE
        seq.taken_over = (seq.last_counter, seq.last_time)
        seq.last_counter, seq.last_time = counter, now
        return Verdict.OK if delta == 1 else Verdict.LOST

    def take_back(self, frame_id: int, verdict: Verdict) -> None:
        """The frame just accepted as ``verdict`` was refused after all (its content is out
        of range): it changes nothing, so its counter is not taken either, and the next
        frame is judged as if it had never come."""
        seq = self._sequences.get(frame_id)
        if seq is None or not verdict.accepted:
            return
        seq.last_counter, seq.last_time = seq.taken_over
        self.counts[verdict] -= 1

    def refuse(self, verdict: Verdict) -> Verdict:
        """Count a frame refused before its ID and data are looked at (not a classic data
        frame: extended ID, remote, FD or error frame) under ``verdict``."""
        self.counts[verdict] += 1
        return verdict

    def restart_streams(self) -> None:
        """Forget the cyclic IDs' sequences and supervision windows (a new session, after
        ENABLE): the next frame of each command stream starts it afresh. Event IDs keep
        theirs, so a replayed old request is still refused."""
        for frame_id in [i for i in self._sequences if self.messages[i].cyclic]:
            del self._sequences[frame_id]

    def reset(self) -> None:
        """Forget every sequence: the next frame of each ID starts a new one."""
        self._sequences.clear()
