"""REST routes of the trial records: start and abort a timed run of the cable gripping task,
list the runs, and the report (Table 3 as JSON, Figure 12 as SVG or PNG, CSV export).

Starting or aborting a trial is not an arm command, so it does not go through
`Station.execute` (no control lock, no link check); it needs the control permission and
is audited the same way. The switch events that end the steps do go through `execute`:
the station passes every accepted command to the recorder (docs/trials.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any, Literal, TypeVar

from fastapi import APIRouter, Depends, Query, Response
from pydantic import BaseModel, Field

from ..errors import BackendError, NotReady
from ..trials import Trial, TrialRecorder, format_table3, table3
from ..trials.csvio import export_csv
from ..trials.recorder import current_step
from .deps import Caller, StationDep, permission
from .models import PROBLEMS, Request
from .security import Permission, Principal
from .station import Station

router = APIRouter(prefix="/trials", tags=["trials"], responses=PROBLEMS)
READ = permission(Permission.READ)  # every GET here; the changes audit (`_audited`)
Result = TypeVar("Result")
Mode = Literal["conventional", "assisted"]
Status = Literal["running", "complete", "aborted"]
NO_CACHE = {"Cache-Control": "no-store"}


class TrialStartIn(Request):
    operator: str = Field(
        min_length=1, max_length=64, description="the subject doing the task, as reported"
    )
    set_index: int = Field(
        ge=1, le=10_000, strict=True, description="the paper's set: done once in each mode"
    )
    mode: Mode = Field(description="conventional tele-operation, or with the assistance")
    source: Literal["page", "runner"] = Field(
        "page", description="a person on the page, or a scripted runner"
    )
    notes: str = Field("", max_length=500, description="free text kept with the trial")


class TrialAbortIn(Request):
    reason: str = Field("", max_length=500, description="why, kept in the trial's notes")


class TrialOut(BaseModel):
    """A trial; durations in s, `started_at`/`ended_at` epoch s, None where not reached."""

    id: int
    operator: str
    set_index: int
    mode: Mode
    source: Literal["page", "runner", "import"]
    started_at: float
    status: Status
    approaching_s: float | None
    seizing_s: float | None
    displacing_s: float | None
    total_s: float | None
    ended_at: float | None
    utc_offset: str | None = Field(
        description="the offset from UTC the times were given in (+HH:MM), null if none"
    )
    notes: str
    step: str | None = Field(description="the step a running trial is in, else null")


def trial_out(trial: Trial) -> TrialOut:
    step = current_step(trial) if trial.status == "running" else None
    return TrialOut(**trial.as_dict(), step=step)


def get_recorder(station: StationDep) -> TrialRecorder:
    recorder = station.trials
    if recorder is None:
        raise NotReady("this station records no trials ([backend.trials] is not set up)")
    return recorder


RecorderDep = Annotated[TrialRecorder, Depends(get_recorder)]


def _audited(
    station: Station,
    who: Principal,
    command: str,
    params: dict,
    what: str,
    action: Callable[[], Result],
) -> Result:
    """Check the permission, run ``action`` and audit the outcome, like `Station.execute`."""
    try:
        station.require(who, Permission.CONTROL, what)
        result = action()
    except (BackendError, ValueError) as exc:
        station.audit.record(who, "rest", command, params, "refused", str(exc))
        raise
    except Exception as exc:
        station.audit.record(who, "rest", command, params, "error", repr(exc))
        raise
    station.audit.record(who, "rest", command, params, "ok")
    return result


@router.post("/start", summary="Start timing a trial: the approaching step begins now")
def start(body: TrialStartIn, station: StationDep, who: Caller) -> TrialOut:
    params = body.model_dump()
    trial = _audited(
        station,
        who,
        "trials.start",
        params,
        "starting a trial",
        lambda: get_recorder(station).start(**params),
    )
    return trial_out(trial)


@router.post("/abort", summary="End the running trial without a result")
def abort(station: StationDep, who: Caller, body: TrialAbortIn | None = None) -> TrialOut:
    reason = (body.reason if body else "") or f"aborted by {who.name}"
    trial = _audited(
        station,
        who,
        "trials.abort",
        {"reason": reason},
        "aborting a trial",
        lambda: get_recorder(station).abort(reason),
    )
    return trial_out(trial)


@router.get("", dependencies=[READ], summary="The trials, oldest first")
def list_trials(
    recorder: RecorderDep,
    status: Status | None = None,
    mode: Mode | None = None,
    operator: Annotated[str | None, Query(max_length=64)] = None,
) -> list[TrialOut]:
    return [trial_out(t) for t in recorder.store.list(status, mode, operator)]


@router.get("/current", dependencies=[READ], summary="The running trial, or null")
def current(recorder: RecorderDep) -> TrialOut | None:
    trial = recorder.current
    return None if trial is None else trial_out(trial)


@router.get(
    "/report",
    dependencies=[READ],
    summary="Table 3: mean step times by mode, reduction, paired t-test",
)
def report(recorder: RecorderDep) -> dict[str, Any]:
    table = table3(recorder.store.list())
    return table.to_dict() | {"text": format_table3(table)}


def _figure(recorder: TrialRecorder, kind: str) -> Response:
    # matplotlib is imported on the first figure, not when the backend starts.
    from ..trials import plots

    trials = recorder.store.list()
    if kind == "svg":
        return Response(plots.boxplot_svg(trials), media_type="image/svg+xml", headers=NO_CACHE)
    return Response(plots.boxplot_png(trials), media_type="image/png", headers=NO_CACHE)


@router.get(
    "/boxplot.svg",
    dependencies=[READ],
    summary="Figure 12: box plots of the step times by mode (SVG)",
    response_class=Response,
    responses={200: {"content": {"image/svg+xml": {}}}},
)
def boxplot_svg(recorder: RecorderDep) -> Response:
    return _figure(recorder, "svg")


@router.get(
    "/boxplot.png",
    dependencies=[READ],
    summary="Figure 12: box plots of the step times by mode (PNG)",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}},
)
def boxplot_png(recorder: RecorderDep) -> Response:
    return _figure(recorder, "png")


@router.get(
    "/export.csv",
    dependencies=[READ],
    summary="Every trial as CSV (docs/trials.md has the columns)",
    response_class=Response,
    responses={200: {"content": {"text/csv": {}}}},
)
def export(recorder: RecorderDep) -> Response:
    headers = NO_CACHE | {"Content-Disposition": 'attachment; filename="uw3hil-trials.csv"'}
    return Response(
        export_csv(recorder.store.list()), media_type="text/csv; charset=utf-8", headers=headers
    )
