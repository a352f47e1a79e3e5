"""The station's side of the IPC: `LoopClient` offers what the station and the routes use
of an in-process `Backend`, for a control loop that runs in a process of its own.

Commands go to the loop and wait for its answer (accepted, or the domain error it
raised). State comes back as snapshots at the loop's publish rate; `view()` is the newest
one, or, when the loop is gone, a view that says so. Estimation, targets and planning
run here: they need only the state and the kinematics, and planning's pre-motion check
(tens of ms of IK) then never runs in the loop's interpreter.

Stop and e-stop never wait on the loop: the station has a CAN connection of its own,
sends UW3_EStop on it for an e-stop, and escalates a stop the loop has not confirmed
within ``stop_confirm_timeout_s`` (or a stop while the loop is gone) to an e-stop.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Client, Connection
from typing import Any

import can

from protocol.messages import ValveCommand
from protocol.resilient_bus import BusDown
from protocol.site import SiteConfig
from protocol.timing import wait_until

from ..app import (
    check_clearance,
    checked_teleop,
    estimation_config,
    make_limits,
    open_streams,
    plan_from_state,
)
from ..assist import Plan, Target, make_target
from ..collision.site import SiteClearance
from ..config import BackendConfig
from ..control.faults import Fault
from ..control.supervisor import Event, EventKind, Mode
from ..errors import BusFault, NotReady
from ..ik import WdlsSolver
from ..kinematics import ArmKinematics
from ..vision import Camera, PoseEstimate, Taps, checked_pose
from .messages import LoopGone, PlanInfo, Snapshot, raise_error, unpack_state
from .server import hang_up
from .station_bus import StationBus
from .view import LoopView, gone_view, view_of

log = logging.getLogger("uw3hil.backend.loop")
RECONNECT_S = 0.1
HEARTBEAT_S = 0.1
POLL_S = 0.02


@dataclass
class _Call:
    done: threading.Event = field(default_factory=threading.Event)
    reply: tuple = ()


class LoopClient:
    def __init__(
        self,
        address: str,
        authkey: bytes,
        config: BackendConfig,
        bus: can.BusABC,
        cameras: Any = None,
        site: SiteConfig | None = None,
    ) -> None:
        self.address, self._authkey, self.config = address, authkey, config
        self.loop_config = config.loop
        self.kinematics = ArmKinematics.from_urdf()
        self.planning_solver = WdlsSolver(self.kinematics)
        self.limits = make_limits(config, self.kinematics)
        self.site = SiteClearance(site or SiteConfig(), config.collision, self.kinematics)
        """The planning side of the arm in its site, following the loop's tool possession
        (`_follow_tool`); planning runs on the caller's thread, under `_site_lock`."""
        self._site_lock = threading.Lock()
        self.cameras = cameras
        self._cameras = None if cameras is None else (Camera(cameras.left), Camera(cameras.right))
        self.streams: dict = {}
        self.clock: Callable[[], float] = time.monotonic
        self.bus = StationBus(bus)
        self._lock = threading.Lock()
        self._conn: Connection | None = None
        self._snapshot: Snapshot | None = None
        self._received_at = -1e9
        self._why = "not connected yet"
        self._was_alive = False
        self._ever_connected = False
        self._loop_events: deque[Event] = deque(maxlen=200)
        self._own_events: deque[Event] = deque(maxlen=50)
        self._merged: list[Event] | None = None
        self._pending: dict[int, _Call] = {}
        self._ids = itertools.count(1)
        self._outbox: queue.Queue = queue.Queue()
        self._closing = threading.Event()
        self._threads = [
            threading.Thread(target=self._connect_forever, name="loop-ipc-read", daemon=True),
            threading.Thread(target=self._send_forever, name="loop-ipc-send", daemon=True),
        ]

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self, streams: bool = True) -> None:
        if streams:
            self.streams = open_streams(self.config, self.cameras)
        for thread in self._threads:
            thread.start()

    def close(self) -> None:
        self._closing.set()
        self._outbox.put(None)
        with self._lock:
            conn = self._conn
        if conn is not None:
            hang_up(conn)
        for thread in self._threads:
            thread.join(timeout=2.0)
        for stream in self.streams.values():
            stream.close()
        self.bus.close()

    # -- state --------------------------------------------------------------------------------
    def view(self) -> LoopView:
        """The newest snapshot, or the loop's absence: dead (its socket closed), never
        connected, or silent for longer than ``loop_timeout_s`` (hung or stopped)."""
        static = {
            "config": self.config,
            "kinematics": self.kinematics,
            "limits": self.limits,
            "cameras": self.cameras,
            "streams": self.streams,
        }
        with self._lock:
            snapshot, why = self._snapshot, self._alive_why()
            if self._merged is None:  # both kinds of events by time, made once per change
                merged = sorted([*self._loop_events, *self._own_events], key=lambda e: e.time)
                self._merged = merged[-200:]
            events = self._merged
        if why is None and snapshot is not None:
            return view_of(snapshot, events, static)
        return gone_view(why or "no state yet", snapshot, events, static)

    def _alive_why(self) -> str | None:
        """None while the loop is there; else why not (call with the lock held)."""
        if self._conn is None:
            return self._why
        age = time.monotonic() - self._received_at
        if age > self.loop_config.loop_timeout_s:
            return f"no state from it for {age * 1000:.0f} ms (hung, stopped or starved)"
        return None

    @property
    def alive(self) -> bool:
        with self._lock:
            return self._alive_why() is None and self._snapshot is not None

    def loop_health(self) -> tuple[str, str | None]:
        return self.view().health

    @property
    def state(self) -> Any:
        return self.view().state

    @property
    def supervisor(self) -> Any:
        return self.view().supervisor

    @property
    def hardware(self) -> Any:
        return self.view().hardware

    @property
    def runner(self) -> Any:
        return self.view().runner

    @property
    def fault(self) -> Fault | None:
        return self.view().fault

    @property
    def activity(self) -> Any:
        return self.view().activity

    def tcp_pose(self) -> Any:
        return self.view().tcp_pose()

    def wait(self, predicate: Callable[[LoopClient], bool], timeout: float) -> bool:
        return wait_until(lambda: predicate(self), timeout)

    # -- stop and e-stop: never waiting on the loop --------------------------------------------
    def estop(self) -> None:
        """UW3_EStop on the station's own bus first, then the loop is told (briefly): it
        sends one on its own link. BusFault when neither could."""
        try:
            self.bus.estop()
            sent = None
        except BusDown as exc:
            sent = exc
        try:
            self._call("estop", timeout=self.loop_config.stop_confirm_timeout_s)
        except LoopGone as exc:
            if sent is not None:
                raise BusFault(
                    f"the e-stop reached no bus: the station's CAN link is down ({sent}) and"
                    f" the control loop is gone ({exc}); the controller's watchdog stops the"
                    " arm once commands stop"
                ) from None

    def stop(self, reason: str = "stop") -> str | None:
        """The loop holds the arm; if it does not confirm in time (or is gone), an e-stop
        goes on the bus from here. What was done instead, or None for a plain stop."""
        timeout = self.loop_config.stop_confirm_timeout_s
        try:
            self._call("stop", reason, timeout=timeout)
            return None
        except LoopGone as exc:
            why = str(exc)
        try:
            self.bus.estop()
        except BusDown as exc:
            raise BusFault(
                f"{reason}: the control loop did not confirm ({why}) and the station's CAN"
                f" link is down ({exc}); the controller's watchdog stops the arm once"
                " commands stop"
            ) from None
        self._send_nowait("estop")  # the loop latches it too, if it ever reads it
        text = f"{reason}: e-stop sent on the bus by the station ({why})"
        self._own_event(EventKind.SWITCH, text)
        log.warning("%s", text)
        return f"e-stop sent: {why}"

    # -- operations ---------------------------------------------------------------------------
    def enable(self, timeout: float = 3.0) -> bool:
        """Reset the controller if it is latched, enable it; True once ENABLED."""
        asked_at = self._call("enable")

        def settled(client: LoopClient) -> bool:
            snapshot = client.view().snapshot
            return snapshot is None or (snapshot.time > asked_at and not snapshot.enable_pending)

        self.wait(settled, timeout)
        view = self.view()
        return (
            view.snapshot is not None
            and not view.supervisor.enable_pending
            and (view.fault is None)
        )

    def set_mode(self, mode: Mode) -> None:
        self._call("set_mode", mode.value, fresh=True)

    def set_tool_possession(self, holding_tool: bool) -> None:
        self._call("set_tool_possession", bool(holding_tool), fresh=True)

    def teleop(
        self,
        velocities: tuple[float, ...],
        jaw: ValveCommand = ValveCommand.STOP,
        tool: ValveCommand = ValveCommand.STOP,
    ) -> None:
        v = checked_teleop(velocities, self.kinematics)
        self._call("teleop", tuple(float(x) for x in v), int(jaw), int(tool))

    def estimate(self, taps: Taps) -> PoseEstimate:
        if self._cameras is None:
            raise NotReady("no camera calibration configured")
        return checked_pose(*self._cameras, taps, estimation_config(self.config))

    def target(self, estimate: PoseEstimate, holding_tool: bool | None = None) -> Target:
        holding = self.view().supervisor.holding_tool if holding_tool is None else holding_tool
        return make_target(estimate, holding, self.config.assist)

    def plan(self, target: Target) -> Plan:
        """A checked plan from the loop's newest state, made here, stored in the loop."""
        view = self.view()
        if view.snapshot is None:
            raise LoopGone(f"the control loop is gone: {view.health[1]}")
        plan = plan_from_state(
            target,
            view.state,
            view.supervisor.mode,
            self.kinematics,
            self.planning_solver,
            self.limits,
            self.config,
        )
        with self._site_lock:
            check_clearance(plan, self.site)
        self._call("store_plan", plan, fresh=True)
        return plan

    def forget_plan(self) -> None:
        with contextlib.suppress(LoopGone):  # a gone loop has no plan either
            self._call("forget_plan", fresh=True)

    def go(self) -> PlanInfo:
        return self._call("go", fresh=True)

    # -- the connection -----------------------------------------------------------------------
    def _call(self, op: str, *args: Any, timeout: float | None = None, fresh: bool = False) -> Any:
        """``op`` in the loop; its result, or the domain error it raised. With ``fresh``,
        returns only once a snapshot taken after it has come, so that whatever the caller
        reads next (the mode a plan is checked against, say) already shows the change."""
        timeout = self.loop_config.command_timeout_s if timeout is None else timeout
        with self._lock:
            why, conn = self._alive_why(), self._conn
        if why is not None or conn is None:
            raise LoopGone(f"the control loop is gone: {why}")
        ident, call = next(self._ids), _Call()
        with self._lock:
            self._pending[ident] = call
        # Past its expiry the loop refuses it: a hung loop that wakes up later must not
        # start what the operator was told had failed.
        self._outbox.put((conn, ("call", ident, op, args, time.monotonic() + timeout)))
        if not call.done.wait(timeout):
            self._pending.pop(ident, None)
            raise LoopGone(f"the control loop did not answer {op} within {timeout * 1000:.0f} ms")
        _, _, outcome, *rest = call.reply
        if outcome == "ok":
            if fresh and len(rest) > 1:
                self._wait_for_snapshot_after(rest[1], timeout)
            return rest[0]
        if outcome == "gone":
            raise LoopGone(f"the control loop is gone: {rest[0]}")
        raise_error(*rest)
        return None

    def _send_nowait(self, op: str, *args: Any) -> None:
        with self._lock:
            conn = self._conn
        if conn is not None:
            self._outbox.put((conn, ("call", 0, op, args, time.monotonic() + 3600.0)))

    def _send_forever(self) -> None:
        """Every send from one thread: one that blocks (a hung loop's full socket) holds
        up no caller, who waits for its answer with a timeout instead."""
        while not self._closing.is_set():
            try:
                item = self._outbox.get(timeout=HEARTBEAT_S)
            except queue.Empty:
                with self._lock:
                    conn = self._conn
                item = None if conn is None else (conn, ("ping",))
            if item is None:
                continue
            conn, message = item
            with contextlib.suppress(OSError, ValueError):
                conn.send(message)

    def _connect_forever(self) -> None:
        while not self._closing.is_set():
            try:
                conn = Client(self.address, family="AF_UNIX", authkey=self._authkey)
            except Exception as exc:  # no loop there yet, or one with another key
                self._note_gone(f"not connected ({type(exc).__name__})", None)
                self._closing.wait(RECONNECT_S)
                continue
            with self._lock:
                self._conn, self._snapshot = conn, None
            why = self._read(conn)
            with contextlib.suppress(OSError):
                conn.close()
            self._note_gone(why, conn)

    def _wait_for_snapshot_after(self, seq: int, timeout: float) -> None:
        def newer(client: LoopClient) -> bool:
            snapshot = client._snapshot
            return snapshot is None or snapshot.seq > seq  # None: reconnected meanwhile

        if not self.wait(newer, timeout):
            raise LoopGone(f"no state from the control loop within {timeout * 1000:.0f} ms")

    def _read(self, conn: Connection) -> str:
        while not self._closing.is_set():
            try:
                ready = conn.poll(POLL_S)
                message = conn.recv() if ready else None
            except (EOFError, OSError):
                return "its connection closed (the process ended)"
            if message is not None:
                self._take(message)
            self._watch_health()
        return "the station is closing"

    def _take(self, message: tuple) -> None:
        if message[0] == "state":
            snapshot: Snapshot = message[1]
            self._follow_tool(snapshot)
            with self._lock:
                self._snapshot, self._received_at = snapshot, time.monotonic()
                if snapshot.events_reset:
                    self._loop_events.clear()
                if snapshot.events_reset or snapshot.events:
                    self._loop_events.extend(snapshot.events)
                    self._merged = None
        elif message[0] == "reply":
            call = self._pending.pop(message[1], None)
            if call is not None:
                call.reply = message
                call.done.set()

    def _watch_health(self) -> None:
        """Say once when the loop goes and when it is back."""
        if self._closing.is_set():
            return
        with self._lock:
            why = self._alive_why() if self._snapshot is not None else "no state yet"
            was, self._was_alive = self._was_alive, why is None
            pid = self._snapshot.pid if self._snapshot is not None else None
        if was and why is not None:
            self._own_event(EventKind.LOOP, f"the control loop is gone: {why}")
            log.error("the control loop is gone: %s", why)
        elif not was and why is None:
            text = f"the control loop (pid {pid}) is connected: nothing moves until Enable"
            self._own_event(EventKind.LOOP, text)
            log.info("%s", text)

    def _note_gone(self, why: str, conn: Connection | None) -> None:
        with self._lock:
            if conn is not None and self._conn is conn:
                self._conn, self._why = None, why
                self._ever_connected = True
            elif conn is None and not self._ever_connected:
                self._why = why  # a loop that was there keeps the reason it went
            pending, self._pending = self._pending, {}
        for call in pending.values():
            call.reply = ("reply", 0, "gone", why)
            call.done.set()
        self._watch_health()

    def _follow_tool(self, snapshot: Snapshot) -> None:
        """Hold or put down the tool in the planning model as the loop's did: put down
        where the arm was in the first snapshot that says it is no longer held."""
        if snapshot.holding_tool == self.site.holding:
            return
        with self._site_lock:
            if snapshot.holding_tool:
                self.site.hold()
            else:
                state = unpack_state(snapshot.state)
                if state is not None:
                    self.site.put_down(state.q)

    def _own_event(self, kind: EventKind, text: str) -> None:
        with self._lock:
            self._own_events.append(Event(time.monotonic(), kind, text))
            self._merged = None
