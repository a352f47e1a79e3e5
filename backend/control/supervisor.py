"""The supervisor: modes, tool possession, stop, e-stop, enable and faults; it picks the
controller that runs each cycle (paper Fig. 10: mode selection and tool possession).

Rules an operator can rely on:
- every switch (mode, tool possession, stop, fault) ends the running motion and clears
  every pending command and plan; nothing resumes by itself;
- stop and e-stop are accepted in every state;
- a fault latches with its reason until `enable` (which also resets the controller);
  enable is refused while the CAN bus is off (nothing it asks could reach the controller);
- commands in the wrong mode or state are refused with a reason and change nothing.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from protocol.can_errors import ErrorState
from protocol.messages import (
    ControllerState,
    ControlMode,
    ControlRequest,
    EStop,
    EStopSource,
    Request,
)

from ..config import AssistConfig
from ..errors import BusFault, NotReady, WrongMode
from .clearance import ClearanceGuard
from .controllers import (
    AssistController,
    AssistResult,
    Demand,
    HoldController,
    TeleopController,
)
from .faults import Fault, FaultCode
from .hardware import ArmState

if TYPE_CHECKING:  # the assist package plans with the kinematics; the loop only keeps it
    from ..assist import Plan

LATCHED = (ControllerState.WATCHDOG, ControllerState.ESTOP, ControllerState.FAULT)
ENABLE_RETRY_S = 0.25
ENABLE_TIMEOUT_S = 3.0


class Mode(enum.Enum):
    TELEOP = "teleop"
    ASSIST = "assist"


class Activity(enum.Enum):
    HOLD = "hold"
    TELEOP = "teleop"
    ASSIST = "assist"


class EventKind(enum.StrEnum):
    """What an event says happened; the value is what the API and the page show."""

    ENABLE = "enable"  # Enable asked
    ENABLED = "enabled"  # the controller reached ENABLED
    PLAN = "plan"  # a plan is ready (the pending plan)
    GO = "go"  # an assisted motion started
    DONE = "done"  # an assisted motion ended within the goal tolerances
    MISSED = "missed"  # an assisted motion ended outside them
    SWITCH = "switch"  # a motion ended: stop, mode change, release, deadman
    FAULT = "fault"  # a fault latched (`Fault`)
    LOOP = "loop"  # the control loop process went or came back (seen by the station)


@dataclass(frozen=True)
class Event:
    time: float
    kind: EventKind
    text: str
    seq: int = 0
    """The supervisor's running number of the event (from 1): a reader follows the log by
    it, as the log itself keeps only its newest `EVENTS_KEPT`."""
    code: FaultCode | None = None
    """What latched, for a `EventKind.FAULT` event (the fault's stable code)."""


EVENTS_KEPT = 200


@dataclass
class Supervisor:
    hold: HoldController
    teleop: TeleopController
    mode: Mode = Mode.TELEOP
    holding_tool: bool = False
    activity: Activity = Activity.HOLD
    fault: Fault | None = None
    assist: AssistController | None = None
    pending_plan: Plan | None = None
    last_state: ArmState | None = None
    events: deque[Event] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    events_logged: int = 0
    outbox: list[ControlRequest | EStop] = field(default_factory=list)
    """What the controller is to be asked (the protocol's own messages), sent by the
    manager: a request with its mode, or an e-stop."""
    assist_config: AssistConfig = field(default_factory=AssistConfig)
    """Tracking-error abort and goal tolerances of the assisted motion."""
    clearance: ClearanceGuard | None = None
    """Slows and stops tele-operation near obstacles (none: not guarded)."""
    last_result: AssistResult | None = None
    now: float = 0.0
    _enable_since: float | None = None
    _last_request_at: float = -math.inf
    _last_mode_request_at: float = -math.inf
    _holding_goal: bool = False
    _estopped: bool = False

    @property
    def clearance_report(self) -> dict | None:
        """While tele-operating: the nearest pair of solids and how much the guard slows
        the command (`ClearanceGuard.report`); else None."""
        if self.activity != Activity.TELEOP or self.clearance is None:
            return None
        return self.clearance.report()

    @property
    def enable_pending(self) -> bool:
        """Enable asked for and not yet done (or failed)."""
        return self._enable_since is not None

    # -- what the operator asks for ---------------------------------------------------------
    def set_mode(self, mode: Mode) -> None:
        self._switch(f"mode {mode.value}")
        self.mode = mode

    def set_tool_possession(self, holding_tool: bool) -> None:
        self._switch("holding the tool" if holding_tool else "not holding the tool")
        self.holding_tool = holding_tool

    def stop(self, reason: str = "stop") -> None:
        """Always accepted: end any motion, hold where the arm comes to rest. The
        controller's HOLD is asked for at once, from the last state seen."""
        self._switch(reason)
        if self.last_state is not None:
            self._drive_controller_mode(self.last_state, self.now)

    def estop(self) -> None:
        self.outbox.append(EStop(EStopSource.BACKEND))
        self._switch("e-stop")
        # Nothing moves until Enable, even before the controller's status says ESTOP.
        self._estopped = True

    def enable(self) -> None:
        """Clear a latched fault and bring the controller to ENABLED (reset if needed);
        `BusFault` while the CAN bus is off, changing nothing."""
        bus = self.last_state.bus if self.last_state is not None else None
        if bus is not None and bus.state == ErrorState.BUS_OFF:
            raise BusFault(
                "the CAN bus is BUS-OFF"
                + (f" ({bus.detail})" if bus.detail else "")
                + ": nothing can reach the arm's controller; Enable once it is back"
                " (ERROR-ACTIVE: restarted, e.g. by restart-ms)"
            )
        self.fault = None
        self._estopped = False
        self._enable_since = self.now
        self._last_request_at = -math.inf
        self._event(EventKind.ENABLE, "enable requested")

    def command_teleop(self, demand: Demand) -> None:
        self._require_mode(Mode.TELEOP, "tele-operation")
        self._require_ready()
        if self.activity != Activity.TELEOP:
            self.hold.reset()
            self.activity = Activity.TELEOP
            self._holding_goal = False
            self._last_mode_request_at = -math.inf
        self.teleop.command(demand, self.now)

    def store_plan(self, plan: object) -> None:
        self._require_mode(Mode.ASSIST, "planning")
        self.pending_plan = plan
        self._event(EventKind.PLAN, "plan ready")

    def start_assist(self, controller: AssistController) -> None:
        self._require_mode(Mode.ASSIST, "an assisted motion")
        self._require_ready()
        if self.activity != Activity.HOLD:
            raise WrongMode(f"the arm is busy ({self.activity.value}): stop first")
        self.pending_plan = None
        self.assist = controller
        self.activity = Activity.ASSIST
        self._holding_goal = False
        self._last_mode_request_at = -math.inf
        self._event(EventKind.GO, "assisted motion started")

    # -- the cycle ----------------------------------------------------------------------------
    def update(self, state: ArmState, now: float, period: float) -> Demand:
        self.now = now
        self.last_state = state
        self._check_faults(state)
        self._drive_enable(state, now)
        self._drive_controller_mode(state, now)
        if self.fault is not None or not state.valid:
            return Demand.zero()
        if self.activity == Activity.TELEOP:
            demand = self.teleop.update(state, now, period)
            if not self.teleop.active:  # released, or the deadman expired: a stop
                self._switch("tele-operation released")
            elif self.clearance is not None:
                velocities = self.clearance.limit(state.q, demand.velocities)
                demand = Demand(velocities, demand.jaw, demand.tool)
            return demand
        if self.activity == Activity.ASSIST and self.assist is not None:
            return self._update_assist(state, now, period)
        return self.hold.update(state, now, period)

    def _update_assist(self, state: ArmState, now: float, period: float) -> Demand:
        assist = self.assist
        demand = assist.update(state, now, period)
        limit_mm = self.assist_config.max_tracking_error_mm
        if assist.tracking_error_m * 1000 > limit_mm:
            self.latch_fault(
                Fault(
                    FaultCode.TRACKING_ERROR,
                    f"tracking error {assist.tracking_error_m * 1000:.0f} mm exceeds "
                    f"{limit_mm:.0f} mm during the assisted motion",
                )
            )
            return Demand.zero()
        if assist.done(now):
            self.activity = Activity.HOLD
            self.hold.reset(assist.q_ref)
            self._holding_goal = True
            result = assist.result(state)
            within = (
                result.position_error_m * 1000 <= self.assist_config.goal_tolerance_mm
                and math.degrees(result.rotation_error_rad) <= self.assist_config.goal_tolerance_deg
            )
            self.last_result = result = dataclasses.replace(result, reached=within)
            self._event(
                EventKind.DONE if within else EventKind.MISSED,
                f"assisted motion finished {result.position_error_m * 1000:.1f} mm and "
                f"{math.degrees(result.rotation_error_rad):.2f} deg from the goal"
                + ("" if within else " (outside the goal tolerance)")
                + "; holding",
            )
            self.assist = None
        return demand

    def _check_faults(self, state: ArmState) -> None:
        if state.bus_fault is not None:
            self.latch_fault(state.bus_fault)
        if state.fault is not None:
            self.latch_fault(state.fault)
            return
        status = state.status
        if status is not None and status.state in LATCHED and self.fault is None:
            moving = self.activity != Activity.HOLD
            if moving or self._enable_since is None:
                self.latch_fault(
                    Fault(FaultCode.CONTROLLER_LATCHED, f"the controller is in {status.state.name}")
                )

    def _drive_enable(self, state: ArmState, now: float) -> None:
        if self._enable_since is None or state.status is None:
            return
        controller = state.status.state
        if controller == ControllerState.ENABLED:
            self._enable_since = None
            self.hold.reset()
            self._event(EventKind.ENABLED, "controller enabled")
            return
        if now - self._enable_since > ENABLE_TIMEOUT_S:
            self._enable_since = None
            self.latch_fault(
                Fault(
                    FaultCode.ENABLE_FAILED,
                    f"enable failed: the controller stayed in {controller.name}",
                )
            )
            return
        if now - self._last_request_at >= ENABLE_RETRY_S:
            request = Request.ENABLE if controller == ControllerState.DISABLED else Request.RESET
            if controller != ControllerState.BOOT:
                self.outbox.append(ControlRequest(request, ControlMode.VELOCITY))
                self._last_request_at = now

    def _drive_controller_mode(self, state: ArmState, now: float) -> None:
        """Stops use the controller's own HOLD (valves closed on its safe-stop ramp, exact
        zero); motion needs VELOCITY. Requests repeat until the status shows the mode."""
        status = state.status
        if status is None or status.state != ControllerState.ENABLED:
            return
        wanted = ControlMode.HOLD if self.activity == Activity.HOLD else ControlMode.VELOCITY
        if self.activity == Activity.HOLD and self._holding_goal:
            wanted = ControlMode.VELOCITY  # the P loop keeps the goal precisely
        if status.mode != wanted and now - self._last_mode_request_at >= ENABLE_RETRY_S:
            self.outbox.append(ControlRequest(Request.SET_MODE, wanted))
            self._last_mode_request_at = now

    # -- helpers -----------------------------------------------------------------------------
    def _switch(self, reason: str) -> None:
        """End the running motion and forget every pending command and plan."""
        if self.activity != Activity.HOLD or self.pending_plan is not None:
            self._event(EventKind.SWITCH, f"{reason}: motion ended, pending commands cleared")
        else:
            self._event(EventKind.SWITCH, reason)
        self.activity = Activity.HOLD
        self.assist = None
        self.pending_plan = None
        self.teleop.clear()
        self.hold.reset()
        self._holding_goal = False
        self._last_mode_request_at = -math.inf  # ask for HOLD at once

    def latch_fault(self, fault: Fault) -> None:
        """Latch a fault (the first one stays, but bus-off replaces error-passive: the
        worse state of the bus is what the operator must know): the arm holds until
        Enable."""
        escalated = (
            self.fault is not None
            and self.fault.code == FaultCode.BUS_ERROR_PASSIVE
            and fault.code == FaultCode.BUS_OFF
        )
        if escalated:
            self.fault = None
        if self.fault is None:
            self.fault = fault
            self._event(EventKind.FAULT, fault.text, fault.code)
            self._switch("fault")

    def _require_mode(self, mode: Mode, what: str) -> None:
        if self.mode != mode:
            raise WrongMode(f"{what} needs mode {mode.value!r}; the mode is {self.mode.value!r}")

    def _require_ready(self) -> None:
        if self.fault is not None:
            raise NotReady(f"faulted: {self.fault}; enable to clear it")
        if self._estopped:
            raise NotReady("e-stop sent: press Enable / reset to recover")
        state = self.last_state
        status = state.status if state else None
        if status is None or not state.valid:
            raise NotReady("no feedback from the controller yet")
        if status.state != ControllerState.ENABLED:
            raise NotReady(f"the controller is {status.state.name}: enable it first")

    def _event(self, kind: EventKind, text: str, code: FaultCode | None = None) -> None:
        self.events_logged += 1
        self.events.append(Event(self.now, kind, text, self.events_logged, code))

    def events_after(self, seq: int) -> list[Event]:
        """The kept events after number ``seq`` (those pushed out of the log are gone).
        Safe beside the loop's thread: the log is copied in one step before it is read."""
        return [event for event in list(self.events) if event.seq > seq]

    @property
    def moving(self) -> bool:
        return self.activity != Activity.HOLD
