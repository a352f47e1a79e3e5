"""The UW3 controller's state machine, command watchdog and valve outputs.

States: BOOT -> DISABLED -> ENABLED, and the latched WATCHDOG, ESTOP and FAULT, which
only an explicit RESET leaves (to DISABLED; ENABLE is a further request). Motion needs
ENABLED in VELOCITY mode and fresh commands: entering that condition zeroes every demand,
so nothing resumes by itself after a stop, a fault or a mode switch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocol.messages import (
    JOINT_GROUPS,
    N_JOINTS,
    ControllerState,
    ControlMode,
    FaultCode,
    Request,
    RequestResult,
    ValveCommand,
)

from .config import EmulatorConfig
from .gripper import Actuator
from .plant import Plant

LATCHED = (ControllerState.WATCHDOG, ControllerState.ESTOP, ControllerState.FAULT)


@dataclass
class Controller:
    config: EmulatorConfig
    plant: Plant
    jaw: Actuator
    tool: Actuator
    state: ControllerState = ControllerState.BOOT
    mode: ControlMode = ControlMode.VELOCITY
    fault_code: FaultCode = FaultCode.NONE
    last_request: Request = Request.NONE
    request_result: RequestResult = RequestResult.NONE
    encoder_failed: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS, dtype=bool))
    boot_until: float = 0.0
    _demand: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    _last_command: dict[str, float] = field(
        default_factory=lambda: dict.fromkeys(JOINT_GROUPS, -math.inf)
    )

    @property
    def moving_allowed(self) -> bool:
        return self.state == ControllerState.ENABLED and self.mode == ControlMode.VELOCITY

    # -- inputs from the bus ------------------------------------------------------------
    def estop(self, now: float) -> None:
        self._enter(ControllerState.ESTOP, now, self.config.estop_ramp_s)

    def request(self, request: Request, mode: ControlMode, now: float) -> RequestResult:
        accepted = self._handle(request, mode, now)
        self.last_request = request
        self.request_result = RequestResult.ACCEPTED if accepted else RequestResult.REFUSED
        return self.request_result

    def command(
        self,
        group: str,
        velocities: tuple[float, ...],
        now: float,
        jaw: ValveCommand | None = None,
        tool: ValveCommand | None = None,
    ) -> None:
        """One accepted command frame: feeds the watchdog; moves only if allowed."""
        self._last_command[group] = now
        if not self.moving_allowed:
            return
        self._demand[list(JOINT_GROUPS[group])] = velocities
        self.plant.command(self._demand)
        if jaw is not None:
            self.jaw.command = jaw
        if tool is not None:
            self.tool.command = tool

    # -- the cycle ------------------------------------------------------------------------
    def update(self, now: float) -> None:
        if self.state == ControllerState.BOOT and now >= self.boot_until:
            self.state = ControllerState.DISABLED
        booting = self.state == ControllerState.BOOT
        if self.encoder_failed.any() and self.state != ControllerState.FAULT and not booting:
            self.fault(FaultCode.ENCODER_FAILURE, now)
        expired_at = self.watchdog_expiry()
        if expired_at is not None and now >= expired_at:
            # The ramp starts when the watchdog expired, not when this cycle noticed.
            self._enter(ControllerState.WATCHDOG, expired_at, self.config.stop_ramp_s)

    def fault(self, code: FaultCode, now: float) -> None:
        self.fault_code = code
        self._enter(ControllerState.FAULT, now, self.config.stop_ramp_s)

    def watchdog_expiry(self) -> float | None:
        """When the watchdog expires if no further command comes (monotonic s), or None
        when it is not watching (only while motion is allowed)."""
        if not self.moving_allowed:
            return None
        oldest = min(self._last_command.values())
        return oldest + self.config.watchdog_timeout_s

    # -- transitions ----------------------------------------------------------------------
    def _handle(self, request: Request, mode: ControlMode, now: float) -> bool:
        if self.state == ControllerState.BOOT:
            return False
        if request == Request.RESET:
            if self.encoder_failed.any():
                return False
            self.fault_code = FaultCode.NONE
            self._enter(ControllerState.DISABLED, now, self.config.stop_ramp_s)
            return True
        if request == Request.ENABLE and self.state == ControllerState.DISABLED:
            self.mode = ControlMode.VELOCITY
            self._enter(ControllerState.ENABLED, now, self.config.stop_ramp_s)
            return True
        if request == Request.DISABLE and self.state in (
            ControllerState.DISABLED,
            ControllerState.ENABLED,
        ):
            self._enter(ControllerState.DISABLED, now, self.config.stop_ramp_s)
            return True
        if request == Request.SET_MODE and self.state in (
            ControllerState.DISABLED,
            ControllerState.ENABLED,
        ):
            self.mode = mode
            self._enter(self.state, now, self.config.stop_ramp_s)
            return True
        return False

    def _enter(self, state: ControllerState, now: float, ramp_s: float) -> None:
        """Every transition stops the valves and forgets the demands it had."""
        self.state = state
        self._demand = np.zeros(N_JOINTS)
        self.plant.stop(now, ramp_s)
        self.jaw.command = ValveCommand.STOP
        self.tool.command = ValveCommand.STOP
        # The watchdog counts from the transition: a fresh ENABLED has a full period.
        self._last_command = dict.fromkeys(JOINT_GROUPS, now)
