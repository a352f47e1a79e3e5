"""One loop snapshot seen through the attributes the station and `api.serialize` read of
an in-process `Backend` (``state``, ``supervisor.mode``, ``runner.stats`` ...), so the
API serialises a snapshot from the loop process exactly as it serialises the live object.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.timing import LatenessStats

from ..config import BackendConfig
from ..control.controllers import AssistResult
from ..control.faults import Fault, FaultCode
from ..control.hardware import ArmState
from ..control.limits import JointLimits
from ..control.supervisor import Activity, Event, Mode
from ..kinematics import ArmKinematics
from .messages import AssistInfo, Snapshot, unpack_rx_errors, unpack_state


@dataclass(frozen=True)
class PathInfo:
    duration: float


@dataclass(frozen=True)
class AssistView:
    """The running motion, read like an `AssistController` (times on the loop's clock)."""

    started: float
    path: PathInfo
    tracking_error_m: float

    def progress(self, now: float) -> float:
        return min(1.0, max(0.0, (now - self.started) / self.path.duration))

    @classmethod
    def of(cls, info: AssistInfo | None) -> AssistView | None:
        if info is None:
            return None
        return cls(info.started, PathInfo(info.duration), info.tracking_error_m)


@dataclass(frozen=True)
class SupervisorView:
    mode: Mode
    activity: Activity
    holding_tool: bool
    fault: Fault | None
    pending_plan: bool | None
    """True when a plan is pending, None when not (read as ``is not None``)."""
    assist: AssistView | None
    last_result: AssistResult | None
    events: Sequence[Event]
    enable_pending: bool
    clearance_report: dict | None = None


@dataclass(frozen=True)
class RunnerView:
    stats: LatenessStats


@dataclass(frozen=True)
class ClientView:
    rx_errors: dict


@dataclass(frozen=True)
class HardwareView:
    client: ClientView
    feedback_age_max_s: float = 0.0


@dataclass
class LoopView:
    """A snapshot of the loop (or of its absence) with the station's static parts."""

    config: BackendConfig
    kinematics: ArmKinematics
    limits: JointLimits
    cameras: Any
    streams: dict
    state: ArmState | None
    supervisor: SupervisorView
    hardware: HardwareView
    runner: RunnerView
    health: tuple[str, str | None] = ("running", None)
    snapshot: Snapshot | None = None
    clock: Callable[[], float] = field(default=time.monotonic)

    @property
    def fault(self) -> Fault | None:
        return self.supervisor.fault

    @property
    def activity(self) -> Activity:
        return self.supervisor.activity

    def tcp_pose(self) -> np.ndarray | None:
        return None if self.state is None else self.kinematics.fk(self.state.q)

    def loop_health(self) -> tuple[str, str | None]:
        return self.health

    def view(self) -> LoopView:
        return self


def view_of(snapshot: Snapshot, events: Sequence[Event], static: dict[str, Any]) -> LoopView:
    supervisor = SupervisorView(
        mode=Mode(snapshot.mode),
        activity=Activity(snapshot.activity),
        holding_tool=snapshot.holding_tool,
        fault=snapshot.fault,
        pending_plan=True if snapshot.pending_plan else None,
        assist=AssistView.of(snapshot.assist),
        last_result=snapshot.last_result,
        events=events,
        enable_pending=snapshot.enable_pending,
        clearance_report=snapshot.clearance,
    )
    return LoopView(
        state=unpack_state(snapshot.state),
        supervisor=supervisor,
        hardware=HardwareView(
            ClientView(unpack_rx_errors(snapshot.rx_errors)), snapshot.feedback_age_max_s
        ),
        runner=RunnerView(
            LatenessStats.of(snapshot.lateness_s, snapshot.overruns, snapshot.cycles)
        ),
        snapshot=snapshot,
        **static,
    )


def gone_view(
    why: str, last: Snapshot | None, events: Sequence[Event], static: dict[str, Any]
) -> LoopView:
    """No loop: nothing known of the arm, no motion, the loop's absence as the fault (a
    restarted loop needs Enable / reset as well); mode, tool possession and the last
    result as the loop last said."""
    supervisor = SupervisorView(
        mode=Mode(last.mode) if last else Mode.TELEOP,
        activity=Activity.HOLD,
        holding_tool=last.holding_tool if last else False,
        fault=Fault(FaultCode.LOOP_GONE, f"the control loop is gone: {why}"),
        pending_plan=None,
        assist=None,
        last_result=last.last_result if last else None,
        events=events,
        enable_pending=False,
    )
    overruns, cycles = (last.overruns, last.cycles) if last else (0, 0)
    return LoopView(
        state=None,
        supervisor=supervisor,
        hardware=HardwareView(
            ClientView(unpack_rx_errors(last.rx_errors) if last else {}),
            last.feedback_age_max_s if last else 0.0,
        ),
        runner=RunnerView(LatenessStats.of((), overruns, cycles)),
        health=("gone", why),
        snapshot=None,
        **static,
    )
