"""The loop body, literally read -> update -> limits -> write, run by a fixed-rate runner.

Nothing raises out of a cycle: an error latches a fault with its reason, and the cycle
still writes a zero demand so the controller's watchdog stays fed and the arm still.
"""

from __future__ import annotations

import logging
import threading

import numpy as np

from protocol.messages import N_JOINTS, EStop, MotionCommand
from protocol.resilient_bus import BusDown

from .controllers import Demand
from .faults import Fault, FaultCode
from .hardware import ArmState, CanHardware
from .limits import JointLimits
from .supervisor import Supervisor

log = logging.getLogger(__name__)


class ControlManager:
    def __init__(self, hardware: CanHardware, supervisor: Supervisor, limits: JointLimits) -> None:
        self.hardware = hardware
        self.supervisor = supervisor
        self.limits = limits
        self.lock = threading.RLock()
        """Held by every cycle and by every command from another thread."""
        self.state: ArmState | None = None
        self.command = np.zeros(N_JOINTS)
        self.cycles = 0

    def cycle(self, now: float, period: float) -> None:
        with self.lock:
            try:
                self.state = state = self.hardware.read(now)
                demand = self.supervisor.update(state, now, period)
                self.send_requests()
                if not state.valid:
                    demand = Demand.zero()
                demand = self.limits.enforce(demand, state.q, self.command, period)
                velocities = self.limits.compensate_deadband(demand.velocities)
            except Exception as exc:  # the loop must outlive any defect
                log.exception("control cycle failed")
                self.supervisor.latch_fault(
                    Fault(FaultCode.INTERNAL, f"internal error in the control cycle: {exc}")
                )
                demand, velocities = Demand.zero(), np.zeros(N_JOINTS)
            self.command = demand.velocities
            self.cycles += 1
            try:
                self.hardware.write(MotionCommand(tuple(velocities), demand.jaw, demand.tool))
            except BusDown:
                pass  # said once by the bus; the stale feedback is latched as a fault
            except Exception as exc:
                log.error("cannot send the command: %s", exc)

    def send_requests(self) -> None:
        """What the supervisor has asked of the controller, on the bus now: each cycle,
        and at once for a stop, which must not wait for the next one."""
        outbox, self.supervisor.outbox = self.supervisor.outbox, []
        for request in outbox:
            try:
                if isinstance(request, EStop):
                    self.hardware.estop()
                else:
                    self.hardware.request(request.request, request.mode)
            except BusDown:
                # Lost with the link (said once by the bus). The controller has stopped
                # on its watchdog; nothing is sent late, Enable starts again afresh.
                log.debug("request %s lost: the CAN link is down", request)
