"""The documents `GET /state`, `GET /events` and `GET /audit` answer with (the WebSocket's
state message is the same document), for the OpenAPI description. The routes return
plain dicts (a state is built 25 times a second per viewer); tests validate real answers
against these models, so the description cannot drift from what is sent."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from protocol.can_errors import ErrorState

from ..control.faults import FaultCode
from ..control.supervisor import Activity, Mode
from .models import ControlOut, PoseOut

ModeName = Literal[tuple(m.value for m in Mode)]  # type: ignore[valid-type]
ActivityName = Literal[tuple(a.value for a in Activity)]  # type: ignore[valid-type]
FaultCodeName = Literal[tuple(c.value for c in FaultCode)]  # type: ignore[valid-type]


class Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ControllerOut(Out):
    """The controller as its status frame says (names of the DBC's value tables)."""

    state: str
    mode: str
    fault_code: str = Field(description="the controller's own fault code (DBC FaultCode)")
    last_request: str
    request_result: str
    rejected_frames: dict[str, int] = Field(description="frames the E2E check refused, by why")


class JointOut(Out):
    name: str
    position_rad: float | None
    velocity_rad_s: float | None
    lower_rad: float | None = Field(description="null: a continuous joint")
    upper_rad: float | None
    soft_lower_rad: float | None
    soft_upper_rad: float | None
    max_velocity_rad_s: float | None
    at_limit: bool


class GripperOut(Out):
    jaw_opening_m: float | None
    jaw_state: str
    tool_opening: float | None = Field(description="0 closed .. 1 open")
    tool_state: str


class MotionOut(Out):
    progress: float | None = Field(description="0 .. 1 of the planned path")
    elapsed_s: float | None
    duration_s: float | None
    tracking_error_mm: float | None


class ResultOut(Out):
    reached: bool = Field(description="within the goal tolerances")
    position_error_mm: float | None
    rotation_error_deg: float | None
    max_tracking_error_mm: float | None


class LinkOut(Out):
    status: Literal["ok", "stale", "down"] = Field(description="down also while BUS-OFF")
    feedback_age_ms: float | None
    detail: str | None
    bus_state: Literal[tuple(s.value for s in ErrorState)] | None = Field(  # type: ignore[valid-type]
        description="the CAN controller's error state (ERROR-ACTIVE, ERROR-WARNING,"
        " ERROR-PASSIVE, BUS-OFF); null without a running control loop"
    )
    error_frames: int | None = Field(description="CAN error frames received since start")
    tx_errors: int | None = Field(description="the transmit error counter, where reported")
    rx_errors: int | None = Field(description="the receive error counter, where reported")


class LoopOut(Out):
    status: str = Field(description="running, or gone (then detail says why)")
    detail: str | None
    rate_hz: float
    jitter_ms_p50: float | None
    jitter_ms_p99: float | None
    jitter_ms_max: float | None
    overruns: int
    cycles: int
    feedback_age_ms_max: float | None = Field(description="the longest feedback gap it saw")


class CameraStatusOut(Out):
    status: str = Field(
        description="connecting, live, stalled, reconnecting, closed, or off (not read)"
    )
    age_ms: float | None = Field(description="the newest frame's age since its capture, ms")
    sequence: int | None
    time_source: Literal["camera", "receipt"] | None = Field(
        None,
        description="where the newest frame's capture time came from: the source's own "
        "stamp (camera) or its arrival at the backend (receipt)",
    )
    source_kind: Literal["mjpeg", "rtsp", "sdp", "v4l2"] | None = Field(
        None, description="the camera's kind of source (docs/camera-sources.md)"
    )


class ClearanceOut(Out):
    """While tele-operating: the nearest two solids and the guard's slowing."""

    bodies: list[str] = Field(description="the arm's solid, then the other (site or arm)")
    distance_mm: float = Field(description="their distance, mm (<= 0: in contact)")
    scale: float = Field(description="the command's scale this cycle, 1 = not slowed, 0 = stopped")
    slowed_by: list[str] | None = Field(description="the two solids that slow it, if any")


class EventOut(Out):
    time_s: float | None = Field(description="the backend's clock, s")
    kind: str
    text: str
    code: FaultCodeName | None = Field(description="a fault event's `fault_code`, else null")


class StateOut(Out):
    """Joints, TCP pose, mode, faults, link health, loop timing (docs/api.md)."""

    time: float = Field(description="UNIX time of this snapshot, s")
    controller: ControllerOut | None
    joints: list[JointOut]
    gripper: GripperOut | None
    tcp: PoseOut | None
    mode: ModeName
    activity: ActivityName
    holding_tool: bool
    clearance: ClearanceOut | None
    fault: str | None = Field(description="the latched fault, for people")
    fault_code: FaultCodeName | None = Field(description="the same, stable, for programs")
    motion: MotionOut | None
    pending_plan: bool
    has_target: bool
    last_result: ResultOut | None
    link: LinkOut
    loop: LoopOut
    cameras: dict[str, CameraStatusOut]
    control: ControlOut
    events: list[EventOut] = Field(description="the newest 8")
    hint: str | None = Field(description="what to do next, when something stands in the way")


class AuditEntryOut(Out):
    id: int
    time: str = Field(description="UTC, ISO 8601")
    time_epoch_s: float | None
    principal: str | None
    role: str | None
    channel: str
    command: str
    params: Any
    result: str = Field(description="ok, refused or error")
    detail: str | None
