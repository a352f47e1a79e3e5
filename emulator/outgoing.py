"""The controller's outgoing frames: what they say (`Reports`, the node's side of them)
and how they are encoded for the price of a few hundred a second (`FrameEncoder`).

`Codec.encode` checks every signal twice (its own messages, then cantools' strict mode)
and computes the CRC through a generic library: about 250 us a frame, a sixth of a core
at the emulator's 620 frames a second. `FrameEncoder` gives the same bytes cheaper: the
range check once, against the DBC's limits cached per message; the packing only when
a message's signals changed since its last frame, and then as one integer: every UW3
signal is a little-endian integer, so a frame is the sum of its signals' raw values
(cantools' own conversion) shifted to their start bits; and the CRC-8/AUTOSAR from a
table. Anything the fast path cannot vouch for (a value outside the DBC range, a wrong
signal set, a message it does not know) goes through `Codec.encode`, which raises the
same `EncodeError` as ever. Tests check both paths give identical frames.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import can
import numpy as np
from cantools.database.can import Message

from protocol.codec import E2E_SIGNALS, Codec, data_id_of
from protocol.e2e import COUNTER_MODULO, E2EReceiver, Verdict, crc8
from protocol.messages import (
    ControllerStatus,
    GripperState,
    Heartbeat,
    JointPositions,
    JointVelocities,
    RxErrorCounts,
)

if TYPE_CHECKING:
    from protocol.timing import FixedRateRunner, ScheduledRunner

    from .controller import Controller
    from .faults import Faults
    from .gripper import Actuator
    from .plant import Plant

log = logging.getLogger("emulator.node")
PROTOCOL_VERSION = 1


@dataclass
class _Spec:
    message: Message
    data_id: int
    names: frozenset[str]
    bounds: tuple[tuple[str, float, float], ...]
    layout: tuple[tuple[str, Callable[[float], int], int, int], ...] | None
    """Per signal: name, cantools' scaled-to-raw conversion, bit mask, start bit; None
    where a signal is not a little-endian integer (cantools packs that message)."""
    key: tuple | None = None
    payload: bytes = b""
    zeros: dict[str, int] = field(default_factory=dict)

    @classmethod
    def of(cls, message: Message) -> _Spec:
        signals = [s for s in message.signals if s.name not in E2E_SIGNALS]
        packable = all(s.byte_order == "little_endian" and not s.is_float for s in signals)
        return cls(
            message,
            data_id_of(message),
            frozenset(s.name for s in signals),
            tuple(
                (
                    s.name,
                    -math.inf if s.minimum is None else s.minimum,
                    math.inf if s.maximum is None else s.maximum,
                )
                for s in signals
            ),
            tuple(
                (s.name, s.conversion.numeric_scaled_to_raw, (1 << s.length) - 1, s.start)
                for s in signals
            )
            if packable
            else None,
            zeros={s.name: 0 for s in message.signals if s.name in E2E_SIGNALS},
        )

    def pack(self, signals: Mapping[str, float]) -> bytes:
        """The payload, E2E bytes zero, of signals `within` the DBC's ranges."""
        if self.layout is None:
            return self.message.encode({**self.zeros, **signals}, strict=False)
        word = 0
        for name, to_raw, mask, start in self.layout:
            word |= (to_raw(signals[name]) & mask) << start  # & mask: two's complement
        return word.to_bytes(self.message.length, "little")

    def within(self, signals: Mapping[str, float]) -> bool:
        """Every signal there, and inside the DBC's range (no slack: that is the codec's)."""
        if signals.keys() != self.names:
            return False
        try:
            for name, low, high in self.bounds:
                if not low <= signals[name] <= high:
                    return False
        except TypeError:  # not a number: the codec says which
            return False
        return True


class FrameEncoder:
    """`Codec.encode`, byte for byte, for the frames one node sends over and over."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._specs = {m.name: _Spec.of(m) for m in codec.db.messages}

    def encode(self, name: str, signals: Mapping[str, float], counter: int) -> can.Message:
        spec = self._specs.get(name)
        if spec is None:
            return self.codec.encode(name, signals, counter)  # raises its EncodeError
        key = tuple(signals.items())
        if key != spec.key:
            if spec.within(signals):
                payload = spec.pack(signals)
            else:  # clamps the DBC's rounding slack, or raises naming the signal
                payload = bytes(self.codec.encode(name, signals, 0).data)
            spec.key, spec.payload = key, bytes(payload)
        data = bytearray(spec.payload)
        data[1] = (data[1] & 0xF0) | (counter % COUNTER_MODULO)
        data[0] = crc8(data, spec.data_id)
        return can.Message(arbitration_id=spec.message.frame_id, is_extended_id=False, data=data)


class Reports:
    """The frames the controller sends, built from the node's state, and their way out:
    alive counters, the encoder, the outgoing-frame faults, the bus. `EmulatorNode`'s."""

    bus: can.BusABC
    clock: Callable[[], float]
    plant: Plant
    controller: Controller
    jaw: Actuator
    tool: Actuator
    receiver: E2EReceiver
    faults: Faults
    encoder: FrameEncoder
    runner: ScheduledRunner | FixedRateRunner
    echo: dict[str, int]
    range_errors: int
    tx_errors: int
    start_time: float
    _tx_counters: dict[str, int]
    _frozen: np.ndarray

    def positions(self) -> JointPositions:
        q = self.plant.measured_positions()
        if self.controller.encoder_failed.any():
            q = np.where(self.controller.encoder_failed, self._frozen_reported(), q)
        return JointPositions(tuple(q.tolist()))

    def _frozen_reported(self) -> np.ndarray:
        p = self.plant
        return np.where(
            p.continuous,
            (self._frozen + math.pi) % (2 * math.pi) - math.pi,
            np.clip(self._frozen, p.lower, p.upper),
        )

    def velocities(self) -> JointVelocities:
        return JointVelocities(tuple(self.plant.measured_velocities().tolist()))

    def gripper_state(self) -> GripperState:
        return GripperState(self.jaw.state, self.jaw.opening, self.tool.state, self.tool.opening)

    def status(self) -> ControllerStatus:
        c = self.controller
        return ControllerStatus(
            state=c.state,
            mode=c.mode,
            request_result=c.request_result,
            last_request=c.last_request,
            fault_code=c.fault_code,
            cmd_echo_a=self.echo["A"],
            cmd_echo_b=self.echo["B"],
            request_echo=self.echo["request"],
            joint_faults=tuple(c.encoder_failed.tolist()),
            jaw_fault=self.jaw.failed,
            tool_fault=self.tool.failed,
            at_min=tuple(self.plant.at_min.tolist()),
            at_max=tuple(self.plant.at_max.tolist()),
        )

    def rx_errors(self) -> RxErrorCounts:
        n = self.receiver.counts
        return RxErrorCounts(
            crc=n[Verdict.CRC],
            unknown_id=n[Verdict.UNKNOWN_ID],
            repeated=n[Verdict.REPEATED],
            sequence=n[Verdict.SEQUENCE],
            length=n[Verdict.LENGTH],
            range=self.range_errors,
        )

    def heartbeat(self) -> Heartbeat:
        stats = self.runner.stats
        return Heartbeat(
            self.controller.state,
            PROTOCOL_VERSION,
            self.clock() - self.start_time,
            stats.percentile(99),
            stats.overruns,
        )

    def _send(self, message, now: float, elapsed: float) -> None:
        for name, signals in message.frames().items():
            counter = self._tx_counters.get(name, -1) + 1
            self._tx_counters[name] = counter % COUNTER_MODULO
            msg = self.encoder.encode(name, signals, counter)
            for out in self.faults.outgoing(msg, now, elapsed):
                self._transmit(out)

    def _transmit(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except Exception as exc:  # a full queue or a lost server must not stop the loop
            self.tx_errors += 1
            if self.tx_errors == 1 or self.tx_errors % 1000 == 0:
                log.warning("CAN send failed (%d so far): %s", self.tx_errors, exc)
