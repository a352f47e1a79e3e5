"""Fault injection: what a HIL engineer breaks on purpose, and when.

A fault spec is ``KIND[=VALUE][@START][+DURATION]`` (times in seconds from emulator
start; no START = at once, no DURATION = for good):

  drop=P        drop each outgoing frame with probability P
  delay=S       deliver every outgoing frame S seconds late
  corrupt=P     flip one random bit of an outgoing frame with probability P
  silence       transmit nothing (the controller keeps running)
  stuck=J       joint J (1 .. N_JOINTS) no longer moves, whatever it is commanded
  encoder=J     joint J's resolver fails: its position freezes, the controller faults
  boot-delay=S  stay in BOOT, silent, for S seconds after start (start-up only)

The same specs work from the CLI (``uw3hil emulator --fault stuck=3@5``), from the rig
configuration (``emulator.faults``) and from Python (`FaultSpec.parse`, `Faults.inject`).
"""

from __future__ import annotations

import heapq
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

from protocol.messages import N_JOINTS

KINDS = {
    "drop": "probability",
    "delay": "seconds",
    "corrupt": "probability",
    "silence": None,
    "stuck": "joint",
    "encoder": "joint",
    "boot-delay": "seconds",
}
_SPEC = re.compile(r"^(?P<kind>[a-z-]+)(=(?P<value>[^@+]+))?(@(?P<start>[^+]+))?(\+(?P<dur>.+))?$")


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    value: float = 0.0
    start_s: float = 0.0
    duration_s: float = math.inf

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        match = _SPEC.match(text.strip())
        if not match or match["kind"] not in KINDS:
            raise ValueError(
                f"bad fault spec {text!r}: expected KIND[=VALUE][@START][+DURATION] "
                f"with KIND one of {', '.join(KINDS)}"
            )
        kind, unit = match["kind"], KINDS[match["kind"]]
        if (match["value"] is None) != (unit is None):
            need = f"a value ({unit})" if unit else "no value"
            raise ValueError(f"bad fault spec {text!r}: {kind} takes {need}")
        try:
            value = float(match["value"] or 0)
            start = float(match["start"] or 0)
            duration = float(match["dur"]) if match["dur"] else math.inf
        except ValueError:
            raise ValueError(f"bad fault spec {text!r}: numbers expected") from None
        spec = cls(kind, value, start, duration)
        spec._validate(text)
        return spec

    def _validate(self, text: str) -> None:
        unit = KINDS[self.kind]
        if unit == "probability" and not 0.0 <= self.value <= 1.0:
            raise ValueError(f"bad fault spec {text!r}: probability must be in [0, 1]")
        if unit == "joint" and self.value not in range(1, N_JOINTS + 1):
            raise ValueError(f"bad fault spec {text!r}: joint must be 1..{N_JOINTS}")
        if unit == "seconds" and not 0.0 <= self.value <= 3600:
            raise ValueError(f"bad fault spec {text!r}: seconds must be in [0, 3600]")
        if not (self.start_s >= 0 and self.duration_s > 0):  # also refuses NaN
            raise ValueError(f"bad fault spec {text!r}: START >= 0 and DURATION > 0 required")
        if self.kind == "boot-delay" and (self.start_s or math.isfinite(self.duration_s)):
            raise ValueError(f"bad fault spec {text!r}: boot-delay takes no START or DURATION")

    def active(self, elapsed: float) -> bool:
        return self.start_s <= elapsed < self.start_s + self.duration_s

    @property
    def joint_index(self) -> int:
        return int(self.value) - 1


@dataclass
class Faults:
    """The active fault set, and the outgoing-frame faults applied on transmit."""

    rng: np.random.Generator
    specs: list[FaultSpec] = field(default_factory=list)
    on_change: Callable[[], None] | None = None
    """Called after every `inject` and `clear` (the node wakes its loop on it)."""
    _delayed: list[tuple[float, int, can.Message]] = field(default_factory=list)
    _sequence: int = 0

    def inject(self, spec: FaultSpec) -> None:
        self.specs.append(spec)
        self._changed()

    def clear(self, kind: str | None = None) -> None:
        self.specs = [s for s in self.specs if kind is not None and s.kind != kind]
        self._changed()

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change()

    def boundaries(self, kinds: tuple[str, ...], after: float) -> float:
        """The first start or end of a fault of one of ``kinds`` later than ``after``
        (elapsed s), or inf: when the joint masks next change."""
        times = (
            t
            for s in self.specs
            if s.kind in kinds
            for t in (s.start_s, s.start_s + s.duration_s)
            if t > after
        )
        return min(times, default=math.inf)

    def next_due(self) -> float:
        """When the earliest held-back frame is due (monotonic s), or inf."""
        return self._delayed[0][0] if self._delayed else math.inf

    def active(self, kind: str, elapsed: float) -> list[FaultSpec]:
        return [s for s in self.specs if s.kind == kind and s.active(elapsed)]

    def joints(self, kind: str, elapsed: float) -> np.ndarray:
        mask = np.zeros(N_JOINTS, dtype=bool)
        for spec in self.active(kind, elapsed):
            mask[spec.joint_index] = True
        return mask

    def boot_delay(self) -> float:
        return max((s.value for s in self.specs if s.kind == "boot-delay"), default=0.0)

    def outgoing(self, msg: can.Message, now: float, elapsed: float) -> list[can.Message]:
        """Frames to put on the bus now: ``msg`` (perhaps dropped, corrupted or held
        back) and any held-back frames that are due."""
        if not self.specs and not self._delayed:
            return [msg]  # nothing injected, nothing held back: the frame as it is
        if not self.active("silence", elapsed) and not self._dropped(elapsed):
            msg = self._corrupted(msg, elapsed)
            delay = sum(s.value for s in self.active("delay", elapsed))
            self._sequence += 1
            heapq.heappush(self._delayed, (now + delay, self._sequence, msg))
        return self.due(now)

    def due(self, now: float) -> list[can.Message]:
        out = []
        while self._delayed and self._delayed[0][0] <= now:
            out.append(heapq.heappop(self._delayed)[2])
        return out

    def _dropped(self, elapsed: float) -> bool:
        return any(self.rng.random() < s.value for s in self.active("drop", elapsed))

    def _corrupted(self, msg: can.Message, elapsed: float) -> can.Message:
        if not any(self.rng.random() < s.value for s in self.active("corrupt", elapsed)):
            return msg
        data = bytearray(msg.data)
        bit = int(self.rng.integers(len(data) * 8))
        data[bit // 8] ^= 1 << (bit % 8)
        return can.Message(
            arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(data)
        )
