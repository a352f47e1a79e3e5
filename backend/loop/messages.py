"""What crosses the IPC between the loop process and the station (docs/control-loop.md).

One duplex `multiprocessing.connection` over a Unix-domain socket, authenticated with a
shared key (HMAC challenge on connect). Every message is a pickled tuple:

station -> loop:  ("call", id, op, args)      a command; the loop answers it once
                  ("ping",)                    the station's heartbeat
loop -> station:  ("reply", id, "ok", value)   accepted; ``value`` is the op's result
                  ("reply", id, "error", kind, text)   refused, a domain error by name
                  ("state", Snapshot)          the loop's state, at the publish rate

Both ends authenticate each other, so unpickling is between two processes of the same
installation that share the key; the key is never written to disk.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import enum
import os
import secrets
import signal
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.can_errors import BusReport
from protocol.e2e import Verdict
from protocol.messages import (
    ActuatorState,
    ControllerState,
    ControllerStatus,
    ControlMode,
    FaultCode,
    GripperState,
    Request,
    RequestResult,
)

from ..control.controllers import AssistResult
from ..control.faults import Fault
from ..control.hardware import ArmState
from ..control.supervisor import Event
from ..errors import BackendError, BusFault, NotFound, NotReady, Unreachable, WrongMode

AUTHKEY_ENV = "UW3HIL_LOOP_AUTHKEY"
PARENT_ENV = "UW3HIL_BACKEND_PARENT"
"""The pid of the `uw3hil backend` that started this process, if one did."""

PR_SET_PDEATHSIG = 1  # prctl(2)

# The errors a refused command may come back as; anything else arrives as RuntimeError.
ERRORS: dict[str, type[Exception]] = {
    cls.__name__: cls
    for cls in (NotReady, WrongMode, NotFound, Unreachable, BusFault, BackendError, ValueError)
}


class LoopGone(NotReady):
    """The control loop process is not there (dead, hung, or not started): HTTP 409."""


@dataclass(frozen=True)
class AssistInfo:
    """The running assisted motion as the API shows it (times on the loop's clock, s)."""

    started: float
    duration: float
    tracking_error_m: float


@dataclass(frozen=True)
class PlanInfo:
    """What `go` answers: the started plan's duration, s."""

    duration_s: float


@dataclass(frozen=True)
class Snapshot:
    """The loop's state at one instant, taken under the loop's lock (SI units; times on
    CLOCK_MONOTONIC, which both processes share)."""

    seq: int
    time: float
    pid: int
    state: tuple | None
    """The `ArmState`, packed (`pack_state`): plain values pickle several times faster
    than dataclasses of enums, and the loop's interpreter pays for every snapshot."""
    rx_errors: dict[str, int]
    """Rejected frames by `Verdict` name."""
    mode: str
    activity: str
    holding_tool: bool
    fault: Fault | None
    pending_plan: bool
    enable_pending: bool
    assist: AssistInfo | None
    last_result: AssistResult | None
    lateness_s: tuple[float, ...]
    """The runner's wake-up lateness over its window (1 s of cycles), s."""
    overruns: int
    cycles: int
    feedback_age_max_s: float = 0.0
    """The oldest the joint feedback has been at a cycle since it first came, s."""
    events: tuple[Event, ...] = ()
    """The supervisor's events since the previous snapshot sent on this connection."""
    events_reset: bool = False
    """True on a connection's first snapshot: ``events`` is the whole list."""
    clearance: dict | None = None
    """`Supervisor.clearance_report`: the nearest solids while tele-operating."""
    extra: dict = field(default_factory=dict)


# The enumerations of the packed dataclasses, by field; every other field is plain.
ENUM_FIELDS: dict[type, dict[str, type]] = {
    ControllerStatus: {
        "state": ControllerState,
        "mode": ControlMode,
        "request_result": RequestResult,
        "last_request": Request,
        "fault_code": FaultCode,
    },
    GripperState: {"jaw_state": ActuatorState, "tool_state": ActuatorState},
}


def _pack(obj: Any) -> tuple | None:
    if obj is None:
        return None
    return tuple(int(v) if isinstance(v, enum.Enum) else v for v in vars(obj).values())


def _unpack(kind: type, values: tuple | None) -> Any:
    if values is None:
        return None
    enums = ENUM_FIELDS[kind]
    names = [f.name for f in dataclasses.fields(kind)]
    return kind(*(enums[n](v) if n in enums else v for n, v in zip(names, values, strict=True)))


def pack_state(state: ArmState | None) -> tuple | None:
    if state is None:
        return None
    return (
        state.q.tolist(),
        state.qdot.tolist(),
        _pack(state.status),
        _pack(state.gripper),
        state.feedback_age_s,
        state.fault,
        state.bus.pack(),
        state.bus_fault,
    )


def unpack_state(packed: tuple | None) -> ArmState | None:
    if packed is None:
        return None
    q, qdot, status, gripper, age, fault, bus, bus_fault = packed
    return ArmState(
        np.array(q),
        np.array(qdot),
        _unpack(ControllerStatus, status),
        _unpack(GripperState, gripper),
        age,
        fault,
        BusReport.unpack(bus),
        bus_fault,
    )


def pack_rx_errors(counts: dict[Verdict, int]) -> dict[str, int]:
    return {verdict.name: n for verdict, n in counts.items()}


def unpack_rx_errors(counts: dict[str, int]) -> dict[Verdict, int]:
    return {Verdict[name]: n for name, n in counts.items()}


def error_reply(ident: int, exc: Exception) -> tuple:
    kind = type(exc).__name__
    if isinstance(exc, BackendError | ValueError) and kind not in ERRORS:
        kind = next(name for name, cls in ERRORS.items() if isinstance(exc, cls))
    elif kind not in ERRORS:
        return ("reply", ident, "error", "RuntimeError", repr(exc))
    return ("reply", ident, "error", kind, str(exc))


def raise_error(kind: str, text: str) -> None:
    raise ERRORS.get(kind, RuntimeError)(text)


def authkey_from_env() -> bytes:
    """The shared key both processes got from `uw3hil backend` (hex in the environment)."""
    value = os.environ.get(AUTHKEY_ENV)
    if not value:
        raise ValueError(
            f"{AUTHKEY_ENV} is not set: `uw3hil backend` sets it for both of its processes"
        )
    return bytes.fromhex(value)


def new_authkey() -> str:
    return secrets.token_hex(32)


def end_with_parent() -> None:
    """Started by `uw3hil backend`: get SIGTERM when it ends, however it ends (even
    SIGKILL), so neither process outlives the command that stands for both (Linux)."""
    parent = os.environ.get(PARENT_ENV)
    if not parent:
        return
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != int(parent):  # it ended before the request above took effect
        os.kill(os.getpid(), signal.SIGTERM)
