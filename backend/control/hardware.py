"""The UW3 controller seen from the backend: read joint feedback, write velocity commands.

`read` drains the bus through the E2E-checking client; only frames that passed the CRC
and alive-counter checks count as feedback, so a sender repeating a stale frame looks
exactly like a silent one. Joint feedback older (by receive time) than its DBC cycle
time plus ``feedback_jitter_budget_s`` is a fault. The continuous wrist roll, wrapped to [-pi, pi)
on the wire, is unwrapped here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from protocol.client import JOINT_PAIRS, UW3Client
from protocol.codec import feedback_period_s
from protocol.messages import (
    N_JOINTS,
    ControllerStatus,
    ControlMode,
    EStopSource,
    GripperState,
    JointPositions,
    JointVelocities,
    MotionCommand,
    Request,
)

from ..config import BackendConfig
from ..kinematics import ArmKinematics
from .faults import Fault, FaultCode

FEEDBACK_FRAMES = (*JOINT_PAIRS[JointPositions], *JOINT_PAIRS[JointVelocities])


@dataclass(frozen=True)
class ArmState:
    """What the backend knows about the arm at one cycle (SI units, joint 1 .. N_JOINTS)."""

    q: np.ndarray
    qdot: np.ndarray
    status: ControllerStatus | None
    gripper: GripperState | None
    feedback_age_s: float
    fault: Fault | None = None
    """Why the feedback cannot be trusted this cycle, or None."""

    @property
    def valid(self) -> bool:
        """Fresh feedback: fit to close a loop on."""
        return self.fault is None and math.isfinite(self.feedback_age_s)


class CanHardware:
    def __init__(
        self,
        bus: can.BusABC,
        config: BackendConfig,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.client = UW3Client(bus, clock=clock)
        self.clock = clock
        self.stale_after_s = feedback_period_s() + config.feedback_jitter_budget_s
        """Feedback older than this is a fault: one DBC cycle time plus the jitter budget."""
        self.feedback_age_max_s = 0.0
        """The oldest the joint feedback has been at a read since it first came, s: the
        longest gap the loop saw (the soak benchmark reports it)."""
        self._continuous = ArmKinematics.from_urdf().continuous
        """The joints that travel wrapped to [-pi, pi) and are unwrapped here: the roll."""
        self._turns = np.zeros(np.count_nonzero(self._continuous))
        """Whole turns counted so far on each continuous joint."""
        self._last_wrapped: np.ndarray | None = None
        self.started = clock()
        self.last_command: MotionCommand | None = None

    def close(self) -> None:
        """Close the bus it was given (once)."""
        self.client.close()

    def read(self, now: float) -> ArmState:
        self.client.poll(0.0)
        positions = self.client.get(JointPositions)
        velocities = self.client.get(JointVelocities)
        received = [self.client.received_at.get(name) for name in FEEDBACK_FRAMES]
        oldest = min((t for t in received if t is not None), default=None)
        age = math.inf if oldest is None or None in received else now - oldest
        fault = None
        if math.isfinite(age):
            self.feedback_age_max_s = max(self.feedback_age_max_s, age)
        if age > self.stale_after_s and not math.isinf(age):
            # Feedback that was there and stopped; none yet at start-up is not a fault.
            fault = Fault(
                FaultCode.STALE_FEEDBACK,
                f"no joint feedback from the controller for {age * 1000:.0f} ms "
                f"(limit {self.stale_after_s * 1000:.0f} ms)",
            )
        q = np.zeros(N_JOINTS) if positions is None else self._unwrapped(positions.positions)
        qdot = np.zeros(N_JOINTS) if velocities is None else np.array(velocities.velocities)
        return ArmState(q, qdot, self.client.status, self.client.get(GripperState), age, fault)

    def _unwrapped(self, positions: tuple[float, ...]) -> np.ndarray:
        q = np.array(positions)
        wrapped = q[self._continuous]
        if self._last_wrapped is not None:
            # A jump of more than half a turn between two readings is the wrap, not motion.
            jump = wrapped - self._last_wrapped
            self._turns -= jump > math.pi
            self._turns += jump < -math.pi
        self._last_wrapped = wrapped
        q[self._continuous] = wrapped + 2 * math.pi * self._turns
        return q

    def write(self, command: MotionCommand) -> None:
        self.last_command = command
        self.client.command(command)

    def request(self, request: Request, mode: ControlMode = ControlMode.VELOCITY) -> None:
        self.client.request(request, mode)

    def estop(self) -> None:
        self.client.estop(EStopSource.BACKEND)
