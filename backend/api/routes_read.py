"""REST routes that only read: state, events, cameras, the current target, control, audit.

Every one needs a token of a role that may read (the router's dependency), the audit log
one that may audit; only the health check is open (`public`)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response

from ..errors import NotReady
from . import serialize
from .deps import StationDep, permission
from .models import (
    PROBLEMS,
    ControlOut,
    EpipolarIn,
    EpipolarOut,
    SnapIn,
    SnapOut,
    TargetOut,
    problem_response,
)
from .security import Permission
from .serialize import events_out
from .state_models import AuditEntryOut, EventOut, StateOut

public = APIRouter(responses=PROBLEMS)
router = APIRouter(responses=PROBLEMS, dependencies=[permission(Permission.READ)])


@public.get(
    "/health",
    summary="Whether the backend can command the arm: 200 ok, 503 down (no token needed)",
    responses={503: {"description": "the CAN link or the control loop is not working"}},
)
def health(station: StationDep, response: Response) -> dict:
    # For supervisors and health checks, so without a token; the controller's state and
    # everything else about the arm stay behind one (GET /state).
    view = station.backend.view()
    link, loop = serialize.link_out(view)["status"], serialize.loop_out(view)["status"]
    up = link == "ok" and loop == "running"
    response.status_code = 200 if up else 503
    return {"status": "ok" if up else "down", "link": link, "loop": loop}


@router.get(
    "/state",
    summary="Joints, TCP pose, mode, faults, link health, loop timing",
    responses={200: {"model": StateOut}},
)
def state(station: StationDep) -> dict:
    return station.state()


@router.get(
    "/events",
    summary="The backend's recent events (up to 200), oldest first",
    responses={200: {"model": list[EventOut]}},
)
def events(station: StationDep) -> list[dict]:
    return events_out(station.backend)


@router.get("/cameras", summary="Both calibrations and stream status")
def cameras(station: StationDep) -> dict:
    return station.cameras_out()


@router.get(
    "/cameras/{camera}/frame.jpg",
    summary="The newest frame, byte for byte as the camera sent it",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}}},
)
def frame(camera: Literal["left", "right"], station: StationDep) -> Response:
    stream = station.backend.streams.get(camera)
    latest = stream.latest() if stream is not None else None
    if latest is None:
        raise NotReady(f"no frame from camera {camera} yet")
    headers = {"X-Sequence": str(latest.sequence), "X-Timestamp": f"{latest.capture_time:.6f}"}
    return Response(latest.jpeg, media_type="image/jpeg", headers=headers)


@router.post("/vision/epipolar", summary="The other view's epipolar curve of a pixel")
def epipolar(body: EpipolarIn, station: StationDep) -> EpipolarOut:
    return EpipolarOut(**station.epipolar(body.camera, body.pixel))


@router.post(
    "/vision/snap",
    summary="A tap snapped to the nearest strong edge or corner of the view's newest frame",
    responses={409: problem_response("not_ready: no frame from that camera yet")},
)
def snap(body: SnapIn, station: StationDep) -> SnapOut:
    return SnapOut(**station.snap(body.camera, body.pixel, body.radius_px, body.kind))


@router.get(
    "/targets/current",
    summary="The current target, with the present tool possession",
    responses={404: problem_response("not_found: no target yet: tap T, X and Y on both views")},
)
def current_target(station: StationDep) -> TargetOut:
    return TargetOut(**station.current_target())


@router.get("/control", summary="Who holds the control lock, and any hand-over request")
def control(station: StationDep) -> ControlOut:
    return ControlOut(**station.control.snapshot())


@router.get(
    "/audit",
    summary="The newest audit entries (role system)",
    responses={200: {"model": list[AuditEntryOut]}},
    dependencies=[permission(Permission.AUDIT)],
)
def audit(station: StationDep, limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[dict]:
    return station.audit.recent(limit)
