"""The UW3 controller seen from the backend: read joint feedback, write velocity commands.

`read` drains the bus through the E2E-checking client; only frames that passed the CRC
and alive-counter checks count as feedback, so a sender repeating a stale frame looks
exactly like a silent one. Joint feedback older (by receive time) than its DBC cycle
time plus ``feedback_jitter_budget_s`` is a fault. The continuous wrist roll, wrapped to [-pi, pi)
on the wire, is unwrapped here.

The CAN controller's error state (ERROR-ACTIVE ... BUS-OFF, protocol/can_errors.py) is
read at every cycle from the error frames the client took in, the interface's
``bus.state`` and the sends it refused. The state becoming ERROR-PASSIVE or BUS-OFF is a
fault (`ArmState.bus_fault`, that cycle only: the operator's Enable clears it, and is
refused while the bus is still off).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from protocol.can_errors import ACTIVE, BusReport, ErrorState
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

log = logging.getLogger(__name__)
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
    bus: BusReport = ACTIVE
    """The CAN controller's error state and the error frames seen."""
    bus_fault: Fault | None = None
    """The error state became ERROR-PASSIVE or BUS-OFF since the last cycle."""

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
        self._worsened_seen = 0
        self._bus_was = ErrorState.ERROR_ACTIVE
        self._reseed_requests = False
        """Requests may have been lost with the bus (bus-off): the next one after it takes
        the controller's RequestEcho + 1 as its counter, as a restarting sender does."""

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
        report, bus_fault = self._bus_state()
        status, gripper = self.client.status, self.client.get(GripperState)
        return ArmState(q, qdot, status, gripper, age, fault, report, bus_fault)

    def _bus_state(self) -> tuple[BusReport, Fault | None]:
        health = self.client.bus_health
        # An interface that cannot say raises: the error frames still can.
        with contextlib.suppress(Exception):
            health.on_interface_state(self.client.bus.state)
        report = health.report()
        if report.state != self._bus_was:  # a line per change, never one per cycle
            self._bus_was = report.state
            log.warning("CAN bus %s (%s)", report.state.value, report.detail)
        if report.state == ErrorState.BUS_OFF:
            self._reseed_requests = True
        if health.worsened == self._worsened_seen:
            return report, None
        self._worsened_seen = health.worsened
        return report, bus_fault(health.worst_entered, report)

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
        self._sent(self.client.command, command)

    def request(self, request: Request, mode: ControlMode = ControlMode.VELOCITY) -> None:
        if self._reseed_requests and self._status_fresh():
            self._reseed_requests = False
            self.client.tx.counters.pop("UW3_ControlRequest", None)  # from RequestEcho
        self._sent(self.client.request, request, mode)

    def _status_fresh(self) -> bool:
        """The controller's status came within the stale limit (it echoes our requests)."""
        at = self.client.received_at.get("UW3_Status")
        bus = self.client.bus_health.state
        return (
            bus != ErrorState.BUS_OFF and at is not None and self.clock() - at < self.stale_after_s
        )

    def estop(self) -> None:
        self._sent(self.client.estop, EStopSource.BACKEND)

    def _sent(self, send: Callable[..., object], *args: object) -> None:
        """A send the interface refused for the bus's state (ENOBUFS, ENETDOWN) is that
        state, read at the next cycle, not an error of the cycle: nothing went, and the
        controller's watchdog stops the arm. Any other failure is the caller's."""
        try:
            send(*args)
        except can.CanOperationError as exc:
            if not self.client.bus_health.on_send_error(exc):
                raise
        else:
            self.client.bus_health.on_sent()


def bus_fault(state: ErrorState, report: BusReport) -> Fault:
    """The fault for the error state ``state``, with what the bus said last."""
    frames = f"{report.error_frames} error frame{'s' if report.error_frames != 1 else ''}"
    said = f"{frames}, the last: {report.detail}" if report.detail else frames
    if state == ErrorState.BUS_OFF:
        return Fault(
            FaultCode.BUS_OFF,
            "CAN bus-off: no command reaches the arm's controller, whose watchdog stops the"
            f" arm; Enable once the bus is back (ERROR-ACTIVE) ({said})",
        )
    return Fault(
        FaultCode.BUS_ERROR_PASSIVE,
        "CAN error-passive: the CAN controller's error counters are high, frames still pass"
        f" but the bus is failing; the arm was stopped, Enable resumes ({said})",
    )
