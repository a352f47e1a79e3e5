"""A small synchronous UW3 client: what a HIL script, the CLI and the benchmarks use to
talk to the controller with nothing but the DBC.

It keeps an alive counter per message, checks every received frame through an
`E2EReceiver`, and keeps the newest decoded value of every controller frame with its
receive time. Error frames (SocketCAN's, or the bus server's) are never data: they go to
`bus_health`, the CAN controller's error state (protocol/can_errors.py).

It owns no thread: call `poll` to take in what has arrived. It owns its bus: `close` (or
leaving a ``with`` block) shuts it down, once.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import can

from .can_errors import BusHealth
from .codec import Codec, Frame
from .e2e import COUNTER_MODULO, E2EReceiver, Verdict, is_classic_data
from .messages import (
    ControllerState,
    ControllerStatus,
    ControlMode,
    ControlRequest,
    EStop,
    EStopSource,
    GripperState,
    Heartbeat,
    JointPositions,
    JointVelocities,
    MotionCommand,
    Request,
    RxErrorCounts,
    joint_frame_names,
)

TYPED = {
    "UW3_Status": ControllerStatus,
    "UW3_RxErrors": RxErrorCounts,
    "UW3_GripperState": GripperState,
    "UW3_Heartbeat": Heartbeat,
}
JOINT_PAIRS = {
    JointPositions: joint_frame_names("UW3_JointPos"),
    JointVelocities: joint_frame_names("UW3_JointVel"),
}
"""The frames a joint-indexed message travels in (a pair for the UW3's six joints)."""


class Transmitter:
    """Encodes typed messages with a per-message alive counter and sends them."""

    def __init__(self, bus: can.BusABC, codec: Codec | None = None) -> None:
        self.bus = bus
        self.codec = codec or Codec()
        self.counters: dict[str, int] = {}

    def frames(self, message: Any) -> list[can.Message]:
        """The frames of ``message``, each with its message's next alive counter."""
        out = []
        for name, signals in message.frames().items():
            counter = (self.counters.get(name, -1) + 1) % COUNTER_MODULO
            self.counters[name] = counter
            out.append(self.codec.encode(name, signals, counter))
        return out

    def send(self, message: Any) -> list[can.Message]:
        """Send each frame of ``message``. A frame that could not be sent (the bus raised)
        gives its counter back: the receiver would otherwise see a jump in the sequence
        for a frame it never had, and may refuse the next ones as out of sequence."""
        before = dict(self.counters)
        frames = self.frames(message)
        for index, frame in enumerate(frames):
            try:
                self.bus.send(frame)
            except Exception:
                for unsent in frames[index:]:
                    name = self.codec.name_of(unsent.arbitration_id)
                    if name in before:
                        self.counters[name] = before[name]
                    else:
                        self.counters.pop(name, None)
                raise
        return frames


class UW3Client:
    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.codec = codec or Codec()
        self.clock = clock
        self.tx = Transmitter(bus, self.codec)
        consumed = self.codec.protected_messages(sender="UW3Controller")
        self.receiver = E2EReceiver(consumed)
        self.latest: dict[str, Frame] = {}
        self.received_at: dict[str, float] = {}
        self.listeners: list[Callable[[Frame, float], None]] = []
        self.bus_health = BusHealth()
        self.closed = False

    def close(self) -> None:
        """Shut the bus down; again is nothing (as python-can's `BusABC.shutdown`)."""
        if not self.closed:
            self.closed = True
            self.bus.shutdown()

    def __enter__(self) -> UW3Client:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- receiving --------------------------------------------------------------------
    def poll(self, timeout: float = 0.0) -> int:
        """Take in every frame that has arrived (waiting up to ``timeout`` for the first)."""
        count = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            now = self.clock()
            if msg.is_error_frame:  # the bus's state, never a frame of the protocol
                self.bus_health.on_error_frame(msg)
            elif not is_classic_data(msg):  # never the controller's: counted, not read
                self.receiver.refuse(Verdict.UNKNOWN_ID)
            elif self.receiver.check(msg.arbitration_id, msg.data, now).accepted:
                frame = self.codec.decode(msg)
                self.latest[frame.name] = frame
                self.received_at[frame.name] = now
                for listener in self.listeners:
                    listener(frame, now)
                count += 1
            msg = self.bus.recv(0.0)
        return count

    def get(self, kind: type) -> Any | None:
        """The newest value of a typed controller message, None until it has arrived."""
        names = JOINT_PAIRS.get(kind) or [n for n, t in TYPED.items() if t is kind]
        if not all(n in self.latest for n in names):
            return None
        return kind.from_frames({n: self.latest[n].signals for n in names})

    @property
    def status(self) -> ControllerStatus | None:
        return self.get(ControllerStatus)

    def wait_for(
        self, predicate: Callable[[UW3Client], bool], timeout: float, poll_s: float = 0.005
    ) -> bool:
        deadline = self.clock() + timeout
        while self.clock() < deadline:
            self.poll(poll_s)
            if predicate(self):
                return True
        return False

    def wait_for_state(self, *states: ControllerState, timeout: float = 2.0) -> bool:
        return self.wait_for(lambda c: c.status is not None and c.status.state in states, timeout)

    @property
    def rx_errors(self) -> dict[Verdict, int]:
        return dict(self.receiver.counts)

    # -- sending ------------------------------------------------------------------------
    def request(self, request: Request, mode: ControlMode = ControlMode.VELOCITY) -> None:
        status = self.status
        if status is not None and "UW3_ControlRequest" not in self.tx.counters:
            # Continue the controller's sequence (see RequestEcho in the DBC).
            self.tx.counters["UW3_ControlRequest"] = status.request_echo
        self.tx.send(ControlRequest(request, mode))

    def estop(self, source: EStopSource = EStopSource.TEST_TOOL) -> None:
        self.tx.send(EStop(source))

    def command(self, command: MotionCommand) -> list[can.Message]:
        return self.tx.send(command)

    def enable(self, timeout: float = 2.0) -> bool:
        """RESET then ENABLE, waiting for each to take effect; True once ENABLED."""
        if not self.wait_for(lambda c: c.status is not None, timeout):
            return False
        if self.status.state != ControllerState.DISABLED:
            self.request(Request.RESET)
            if not self.wait_for_state(ControllerState.DISABLED, timeout=timeout):
                return False
        self.request(Request.ENABLE)
        return self.wait_for_state(ControllerState.ENABLED, timeout=timeout)
