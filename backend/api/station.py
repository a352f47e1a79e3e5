"""The operator station: the backend plus who may command it, the control lock, the
current target and the audit log. REST routes and WebSocket messages both come through
`Station.execute`, so permissions, the lock and the audit are the same on either path.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, TypeVar

import cv2
import numpy as np

from protocol.errors import ConfigError
from protocol.messages import ValveCommand

from ..app import Backend
from ..config import ApiConfig
from ..control.faults import fault_fields
from ..control.supervisor import Mode
from ..errors import (
    AuditUnavailable,
    BackendError,
    BusFault,
    Forbidden,
    NotFound,
    NotReady,
    PathCollision,
    StalePlan,
    StaleView,
    Unauthorized,
)
from ..vision import Camera, ImageTaps, PoseEstimate, Taps
from ..vision.snap import snap as snap_to_image
from . import serialize
from .audit import AuditLog
from .control_lock import ControlLock
from .overlays import epipolar_curve
from .security import ROLE_PERMISSIONS, Permission, Principal, TokenStore

if TYPE_CHECKING:
    from ..loop.client import LoopClient
    from ..trials import TrialRecorder

log = logging.getLogger("uw3hil.backend.api")
Result = TypeVar("Result")

# command -> (what the role must be allowed, whether the control lock is needed)
COMMANDS: dict[str, tuple[Permission, bool]] = {
    "stop": (Permission.STOP, False),
    "estop": (Permission.STOP, False),
    # The target is what Go drives to: only the holder of the control lock may change it.
    "estimate": (Permission.ESTIMATE, True),
    "clear_target": (Permission.ESTIMATE, True),
    "enable": (Permission.CONTROL, True),
    "mode": (Permission.CONTROL, True),
    "tool_possession": (Permission.CONTROL, True),
    "plan": (Permission.CONTROL, True),
    "go": (Permission.CONTROL, True),
    "teleop": (Permission.CONTROL, True),
    "control.acquire": (Permission.CONTROL, False),
    "control.release": (Permission.CONTROL, False),
    "control.request": (Permission.CONTROL, False),
    "control.deny": (Permission.CONTROL, False),
    "control.take_over": (Permission.CONTROL, False),
}
# commands that need the arm's feedback to be fresh: without it they are a bus fault (503)
NEEDS_LINK = frozenset({"enable", "plan", "go", "teleop"})
# Acknowledged only once their audit row is on disk. Stops are not held up by a disk:
# they act, answer, and their rows follow.
AUDITED_BEFORE_ACK = frozenset(COMMANDS) - {"stop", "estop"}
AUDIT_WAIT_S = 2.0
PLAN_ID_CHARS = 12
VALVES = {"stop": ValveCommand.STOP, "open": ValveCommand.OPEN, "close": ValveCommand.CLOSE}


class Station:
    """``backend`` is the in-process `Backend` or a `LoopClient` of a loop process: both
    offer the same operations and a `view()` to read the state from."""

    def __init__(
        self,
        backend: Backend | LoopClient,
        config: ApiConfig,
        tokens: TokenStore,
        audit: AuditLog,
        trials: TrialRecorder | None = None,
    ) -> None:
        if backend.cameras is None:
            raise ValueError("the operator station needs the cameras' calibration")
        self.backend, self.config, self.tokens, self.audit = backend, config, tokens, audit
        self.trials = trials
        self.cameras = (Camera(backend.cameras.left), Camera(backend.cameras.right))
        self.control = ControlLock(config.handover_timeout_s, on_change=self._control_changed)
        self._estimate: PoseEstimate | None = None
        self._plan_id: str | None = None  # of the plan pending in the backend, as previewed
        self._lock = threading.Lock()

    # -- who ----------------------------------------------------------------------------------
    def reload_tokens(self) -> None:
        """Read the tokens again (SIGHUP): revoked ones stop working at once, new ones start.
        A file that does not load leaves the tokens as they were, and says why."""
        try:
            tokens = TokenStore.from_config(self.config)
        except (ConfigError, ValueError) as exc:
            log.error("tokens not reloaded, the old ones stay: %s", exc)
            return
        if not len(tokens):
            log.error("tokens not reloaded: the new set is empty, the old ones stay")
            return
        self.tokens = tokens
        log.info("tokens reloaded: %s", ", ".join(tokens.names))

    def authenticate(self, token: str | None) -> Principal:
        principal = self.tokens.lookup(token)
        if principal is None:
            raise Unauthorized(
                "a valid bearer token is needed (Authorization: Bearer <token>); this one is"
                " unknown, revoked or expired"
                if token
                else "no token: send Authorization: Bearer <token>"
            )
        return principal

    def require(self, who: Principal, permission: Permission, what: str) -> None:
        if not who.may(permission):
            allowed = ", ".join(sorted(p.value for p in ROLE_PERMISSIONS[who.role]))
            raise Forbidden(
                f"{what} is not allowed for role {who.role.value!r} ({who.name}); "
                f"that role may: {allowed}"
            )

    def execute(
        self,
        who: Principal,
        channel: str,
        command: str,
        params: Mapping[str, Any] | None,
        action: Callable[[], Result],
        wait_for_audit: bool = True,
    ) -> Result:
        """Check the role and the lock, run ``action``, and audit the outcome either way.

        An accepted command's row is on disk before this returns, unless the caller waits
        for it itself (``wait_for_audit=False``, `AuditLog.when_written`): the WebSocket,
        which must not block its event loop."""
        permission, needs_control = COMMANDS[command]
        try:
            self.require(who, permission, command.replace("_", " "))
            if needs_control:
                self.control.require(who, f"command {command.replace('_', ' ')}")
            if command in NEEDS_LINK:
                self._require_link()
            result = action()
        except (BackendError, ValueError) as exc:
            self.audit.record(who, channel, command, params, "refused", str(exc))
            raise
        except Exception as exc:
            self.audit.record(who, channel, command, params, "error", repr(exc))
            raise
        if needs_control:
            self.control.commanded(who)
        durable = command in AUDITED_BEFORE_ACK
        receipt = self.audit.record(who, channel, command, params, "ok", durable=durable)
        if durable and wait_for_audit and not self.audit.wait(receipt, AUDIT_WAIT_S):
            raise AuditUnavailable(
                f"{command} was carried out, but its audit record could not be written"
                f" within {AUDIT_WAIT_S:g} s; the station's log says why"
            )
        if self.trials is not None:
            try:
                self.trials.on_command(command, params, "ok", time.time())
            except Exception:
                # Timing a trial must never turn an accepted command into a failed one.
                log.exception("trials: %s could not be recorded", command)
        return result

    def _require_link(self) -> None:
        status, why = self.backend.loop_health()
        if status != "running":
            raise NotReady(f"the control loop is gone: {why}; motion waits for it and Enable")
        link = serialize.link_out(self.backend)
        if link["bus_state"] == "BUS-OFF":
            raise BusFault(
                f"{link['detail']}: nothing can reach the arm's controller; motion and Enable"
                " wait until the bus is back (ERROR-ACTIVE)"
            )
        if link["status"] != "ok":
            raise BusFault(
                f"the CAN link to the arm's controller is {link['status']}"
                + (f" ({link['detail']})" if link["detail"] else "")
                + ": motion commands wait for fresh feedback"
            )

    def _control_changed(self, old: Principal | None, new: Principal | None, why: str) -> None:
        # Control changing hands must never hand over a motion in progress.
        if old is not None:
            self.backend.stop(f"control passed from {old.name} ({why})")
        log.info("control: %s -> %s (%s)", old and old.name, new and new.name, why)

    # -- operations (called through execute) -------------------------------------------------
    def stop(self, who: Principal) -> str | None:
        """None for a stop the loop confirmed; else what the station did instead (an
        e-stop on the bus, when the loop is gone or did not confirm in time)."""
        return self.backend.stop(f"stop by {who.name}")

    def estop(self, who: Principal) -> None:
        self.backend.estop()

    def enable(self) -> None:
        if not self.backend.enable():
            fault = self.backend.fault
            raise NotReady(fault.text if fault else "the controller did not enable")

    def set_mode(self, mode: Mode) -> None:
        self.backend.set_mode(mode)

    def set_tool_possession(self, holding_tool: bool) -> None:
        self.backend.set_tool_possession(holding_tool)

    def teleop(self, velocities: tuple[float, ...], jaw: str, tool: str) -> None:
        self.backend.teleop(velocities, VALVES[jaw], VALVES[tool])

    def estimate(self, taps: Mapping[str, Mapping[str, tuple[float, float]]]) -> dict:
        self.check_views_live()
        estimate = self.backend.estimate(
            Taps(*(ImageTaps(*(taps[side][k] for k in "txy")) for side in serialize.SIDES))
        )
        with self._lock:
            self._estimate = estimate
            self._plan_id = None
        self.backend.forget_plan()  # it was made for another target
        return self.current_target()

    def check_views_live(self) -> None:
        """StaleView unless every camera that is read is live: taps on a picture that
        stopped may no longer show where the object is. Cameras not read (streams off)
        are not judged."""
        for side in serialize.SIDES:
            stream = self.backend.streams.get(side)
            status = None if stream is None else stream.status
            if status in (None, "live"):
                continue
            frame = stream.latest()
            if frame is None:
                raise StaleView(
                    f"camera {side} is {status} and has shown no picture yet: "
                    "tap T, X and Y once its view is live"
                )
            age = time.time() - frame.capture_time
            raise StaleView(
                f"camera {side} is {status}: its newest frame is {age:.1f} s old, and the "
                "taps on it may not show where the object is now; tap again once its view "
                "is live"
            )

    def clear_target(self) -> None:
        """Forget the target and the plan made to it: nothing can go to a target no
        screen shows any more."""
        with self._lock:
            self._estimate = None
            self._plan_id = None
        self.backend.forget_plan()

    def current_target(self) -> dict:
        """The current target with the present tool possession (the offset follows it)."""
        with self._lock:
            estimate = self._estimate
        if estimate is None:
            raise NotFound("no target: tap T, X and Y on both views first")
        return serialize.target_out(self.backend.target(estimate), self.cameras)

    def plan(self) -> dict:
        with self._lock:
            estimate = self._estimate
        if estimate is None:
            raise NotReady("no target to plan to: tap T, X and Y on both views first")
        try:
            plan = self.backend.plan(self.backend.target(estimate))
        except PathCollision as exc:  # the page draws the refused path, its stretch red
            if exc.plan is not None:
                refused = serialize.preview_out(exc.plan, self.cameras)
                exc.collision |= {"path": refused["path"], "samples": refused["samples"]}
            raise
        preview = serialize.preview_out(plan, self.cameras)
        preview["plan_id"] = plan_id(preview)
        with self._lock:
            if self._estimate is not estimate:  # the target changed while this was planned
                self.backend.forget_plan()
                raise StalePlan("the target changed while the path was planned: preview again")
            self._plan_id = preview["plan_id"]
        return preview

    def go(self, confirmed: str) -> dict:
        """Start the pending plan, if it is the one the caller previewed (``confirmed``)."""
        with self._lock:
            pending = self._plan_id
        if pending is None:
            raise NotReady("no plan to run: press Preview path first")
        if confirmed != pending:
            raise StalePlan(
                f"plan {confirmed} is not the pending plan ({pending}): the target or the path"
                " changed since that preview; preview again and check it"
            )
        plan = self.backend.go()
        with self._lock:
            self._plan_id = None  # a plan runs once
        return {"duration_s": round(plan.duration_s, 3), "plan_id": pending}

    # -- reading ------------------------------------------------------------------------------
    def epipolar(self, camera: str, pixel: tuple[float, float]) -> dict:
        index = serialize.SIDES.index(camera)
        other = 1 - index
        points = epipolar_curve(self.cameras[index], self.cameras[other], pixel)
        return {"camera": serialize.SIDES[other], "points": points}

    def snap(self, camera: str, pixel: tuple[float, float], radius_px: float, kind: str) -> dict:
        """A tap snapped onto the newest frame of ``camera`` (`backend.vision.snap`)."""
        stream = self.backend.streams.get(camera)
        latest = stream.latest() if stream is not None else None
        if latest is None:
            raise NotReady(f"no frame from camera {camera} yet: nothing to snap to")
        image = cv2.imdecode(np.frombuffer(latest.jpeg, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise NotReady(f"the newest frame from camera {camera} cannot be decoded")
        found = snap_to_image(image, pixel, radius_px, kind)
        answer = {"camera": camera, "sequence": latest.sequence}
        if found is None:
            return answer | dict.fromkeys(("snapped", "line", "kind", "strength", "distance_px"))
        return answer | {
            "snapped": list(found.point),
            "line": None if found.line is None else [list(p) for p in found.line],
            "kind": found.kind,
            "strength": round(found.strength, 1),
            "distance_px": round(found.distance_px, 3),
        }

    def cameras_out(self) -> dict:
        calibrations = self.backend.cameras
        status = serialize.cameras_status_out(self.backend)
        return {
            # Not the source: an RTSP camera's URL may carry its password.
            side: getattr(calibrations, side).model_dump(mode="json", exclude={"source"})
            | {"stream": status[side]}
            for side in serialize.SIDES
        }

    def state(self) -> dict:
        backend = self.backend.view()  # one snapshot for the whole answer
        supervisor = backend.supervisor
        tcp = backend.tcp_pose()
        with self._lock:
            has_target = self._estimate is not None
        state = {
            "time": time.time(),  # UNIX time of this snapshot, s
            "controller": serialize.controller_out(backend),
            "joints": serialize.joints_out(backend),
            "gripper": serialize.gripper_out(backend),
            "tcp": None if tcp is None else serialize.pose_out(tcp),
            "mode": supervisor.mode.value,
            "activity": supervisor.activity.value,
            "holding_tool": supervisor.holding_tool,
            "clearance": supervisor.clearance_report,
            **fault_fields(supervisor.fault),
            "motion": serialize.motion_out(backend),
            "pending_plan": supervisor.pending_plan is not None,
            "has_target": has_target,
            "last_result": serialize.result_out(backend),
            "link": serialize.link_out(backend),
            "loop": serialize.loop_out(backend),
            "cameras": serialize.cameras_status_out(backend),
            "control": self.control.snapshot(),
            "events": serialize.events_out(backend, last=8),
        }
        state["hint"] = hint(state)
        return state


def plan_id(preview: Mapping[str, Any]) -> str:
    """A short hash of a preview (its goal, timing and path): the page shows it, and Go
    sends it back, so that Go can only start the very plan the operator looked at."""
    text = json.dumps(preview, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:PLAN_ID_CHARS]


BUS_FAULTS = ("bus_off", "bus_error_passive")


def bus_hint(state: dict) -> str | None:
    """While the CAN bus is off, or after it failed: what the operator can do about it."""
    bus = state["link"].get("bus_state")
    if bus == "BUS-OFF":
        return (
            "the CAN bus is off (BUS-OFF): no command reaches the arm's controller, whose"
            " watchdog stops the arm; check the cable, termination and bit rate; Enable is"
            " refused until the bus is back"
        )
    if state.get("fault_code") not in BUS_FAULTS:
        return None
    if bus == "ERROR-PASSIVE":
        return (
            "the CAN bus is still ERROR-PASSIVE (frames pass, errors are frequent): find"
            " the cause; Enable / reset resumes on it"
        )
    return f"the CAN bus is back ({bus}): press Enable / reset to resume"


def hint(state: dict) -> str | None:
    """What the operator should do next, when something stands in the way."""
    controller = state["controller"]
    if state.get("loop", {}).get("status") == "gone":
        return (
            "the control loop is not running: the controller's watchdog stops the arm; restart"
            " the backend, then press Enable / reset"
        )
    if (bus := bus_hint(state)) is not None:
        return bus
    if state["link"]["status"] == "down" or controller is None:
        return "no feedback from the arm's controller: check the CAN link and the controller"
    if controller.get("fault_code") == "COMMAND_SEQUENCE":
        return (
            "the controller saw a second sender on its command frames (a replay, a faulty"
            " gateway): find and stop it, then press Enable / reset"
        )
    if state["fault"]:
        return "make the cause safe, then press Enable / reset to clear the fault"
    if controller["state"] in ("ESTOP", "WATCHDOG", "FAULT"):
        return f"the controller is in {controller['state']}: press Enable / reset"
    if controller["state"] == "DISABLED":
        return "the controller is disabled: take control and press Enable"
    if state["link"]["status"] == "stale":
        return "the controller's feedback is late: motion is stopped until it is fresh"
    stalled = [
        side for side, cam in state["cameras"].items() if cam["status"] not in ("live", "off")
    ]
    if stalled:
        return (
            f"camera {', '.join(stalled)} not live: taps on its last frame are refused until"
            " its view is live again"
        )
    if state["control"]["holder"] is None:
        return "nobody is in control: take control to command motion"
    return None
