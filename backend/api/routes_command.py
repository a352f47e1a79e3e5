"""REST routes that command: targets, plan and go, stop and e-stop, modes, teleop, control.

Each route is one `Station.execute` call: the role, the control lock and the audit are
handled there, the same as for the WebSocket's commands.
"""

from __future__ import annotations

from fastapi import APIRouter

from .deps import Caller, StationDep
from .models import (
    PROBLEMS,
    Ack,
    ControlOut,
    Empty,
    GoIn,
    ModeIn,
    PreviewOut,
    ReleaseIn,
    TapsIn,
    TargetOut,
    TeleopIn,
    ToolPossessionIn,
    problem_response,
)

# Each route's name is its command (`station.COMMANDS`): what a refused request is audited
# as, before its handler runs (api/errors.py), whatever the function is called.
router = APIRouter(responses=PROBLEMS)


@router.post(
    "/targets",
    name="estimate",
    summary="Estimate the object pose from six taps (eqs. 1-6)",
    responses={
        409: problem_response(
            "not_in_control, or stale_view: a camera that is read is not live (its picture "
            "stopped; taps on its last frame are refused)"
        )
    },
)
def estimate(body: TapsIn, station: StationDep, who: Caller) -> TargetOut:
    taps = body.model_dump()
    return TargetOut(
        **station.execute(who, "rest", "estimate", taps, lambda: station.estimate(taps))
    )


@router.delete("/targets/current", name="clear_target", summary="Forget the current target")
def clear_target(station: StationDep, who: Caller) -> Ack:
    station.execute(who, "rest", "clear_target", None, station.clear_target)
    return Ack(detail="target cleared")


@router.post(
    "/plan", name="plan", summary="Plan and check a path to the current target (a preview)"
)
def plan(station: StationDep, who: Caller, body: Empty | None = None) -> PreviewOut:
    return PreviewOut(**station.execute(who, "rest", "plan", None, station.plan))


@router.post("/go", name="go", summary="Start the pending plan, named by its preview's plan_id")
def go(body: GoIn, station: StationDep, who: Caller) -> Ack:
    params = body.model_dump()
    started = station.execute(who, "rest", "go", params, lambda: station.go(body.plan_id))
    return Ack(
        detail=f"assisted motion of plan {started['plan_id']} started ({started['duration_s']} s)"
    )


# Stop and e-stop take no body: whatever is sent is ignored unread (api/guard.py), so
# neither its content, its type nor its size can refuse or delay a stop.
@router.post(
    "/stop", name="stop", summary="End any motion and hold (every role, always; any body ignored)"
)
def stop(station: StationDep, who: Caller) -> Ack:
    instead = station.execute(who, "rest", "stop", None, lambda: station.stop(who))
    return Ack(detail=instead or "stopped: holding")


@router.post(
    "/estop",
    name="estop",
    summary="Controller e-stop, latched until enable (every role, always; any body ignored)",
)
def estop(station: StationDep, who: Caller) -> Ack:
    station.execute(who, "rest", "estop", None, lambda: station.estop(who))
    return Ack(detail="e-stop sent: press Enable / reset to recover")


@router.post("/enable", name="enable", summary="Reset a latched controller and enable it")
def enable(station: StationDep, who: Caller, body: Empty | None = None) -> Ack:
    station.execute(who, "rest", "enable", None, station.enable)
    return Ack(detail="controller enabled")


@router.put("/mode", name="mode", summary="Mode selection: teleop or assist (stops any motion)")
def mode(body: ModeIn, station: StationDep, who: Caller) -> Ack:
    params = {"mode": body.mode.value}
    station.execute(who, "rest", "mode", params, lambda: station.set_mode(body.mode))
    return Ack(detail=f"mode {body.mode.value}")


@router.put(
    "/tool-possession",
    name="tool_possession",
    summary="Whether the arm holds the tool (stops any motion)",
)
def tool_possession(body: ToolPossessionIn, station: StationDep, who: Caller) -> Ack:
    params = body.model_dump()
    station.execute(
        who,
        "rest",
        "tool_possession",
        params,
        lambda: station.set_tool_possession(body.holding_tool),
    )
    return Ack(detail="holding the tool" if body.holding_tool else "not holding the tool")


@router.post(
    "/teleop", name="teleop", summary="Joint velocities, jaw and tool, valid for the deadman time"
)
def teleop(body: TeleopIn, station: StationDep, who: Caller) -> Ack:
    params = body.model_dump()
    station.execute(
        who,
        "rest",
        "teleop",
        params,
        lambda: station.teleop(body.velocities_rad_s, body.jaw, body.tool),
    )
    return Ack(detail="commanded")


@router.post(
    "/control/acquire", name="control.acquire", summary="Take the control lock if it is free"
)
def acquire(station: StationDep, who: Caller, body: Empty | None = None) -> ControlOut:
    station.execute(who, "rest", "control.acquire", None, lambda: station.control.acquire(who))
    return ControlOut(**station.control.snapshot())


@router.post(
    "/control/release",
    name="control.release",
    summary="Give up control, or hand it to the requester",
)
def release(station: StationDep, who: Caller, body: ReleaseIn | None = None) -> ControlOut:
    to = body.to if body else None
    station.execute(
        who, "rest", "control.release", {"to": to}, lambda: station.control.release(who, to)
    )
    return ControlOut(**station.control.snapshot())


@router.post("/control/request", name="control.request", summary="Ask the holder for a hand-over")
def request(station: StationDep, who: Caller, body: Empty | None = None) -> ControlOut:
    station.execute(who, "rest", "control.request", None, lambda: station.control.request(who))
    return ControlOut(**station.control.snapshot())


@router.post("/control/deny", name="control.deny", summary="Refuse the pending hand-over request")
def deny(station: StationDep, who: Caller, body: Empty | None = None) -> ControlOut:
    station.execute(who, "rest", "control.deny", None, lambda: station.control.deny(who))
    return ControlOut(**station.control.snapshot())


@router.post(
    "/control/take-over",
    name="control.take_over",
    summary="Take control from its holder now (audited; the holder's motion is stopped)",
)
def take_over(station: StationDep, who: Caller, body: Empty | None = None) -> ControlOut:
    station.execute(who, "rest", "control.take_over", None, lambda: station.control.take_over(who))
    return ControlOut(**station.control.snapshot())
