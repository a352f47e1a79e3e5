"""The loop process's side of the IPC: it listens, answers the station's commands and
sends it the loop's state; when the station goes, the arm holds and the loop waits.

One station at a time: a new connection replaces the old one (and holds the arm, as
any change of station does). Commands run on the connection's reader thread under the
loop's lock, exactly as the in-process `Backend` runs them on an API thread.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection, Listener
from typing import Any

from protocol.messages import ValveCommand

from ..app import Backend
from ..config import LoopConfig
from ..control.supervisor import Activity, Event, Mode
from ..errors import NotReady
from .messages import AssistInfo, PlanInfo, Snapshot, error_reply, pack_rx_errors, pack_state

log = logging.getLogger("uw3hil.backend.loop")
ALWAYS = frozenset({"stop", "estop"})
"""Obeyed however late they arrive; any other command past its expiry is refused."""


def take_snapshot(backend: Backend, seq: int, last_event: int | None = None) -> Snapshot:
    """The loop's state under its lock, with the events after number ``last_event``;
    cheap (references and a few small copies)."""
    supervisor, stats = backend.supervisor, backend.runner.stats
    with backend.manager.lock:
        events, reset = new_events(list(supervisor.events), last_event)
        assist = supervisor.assist
        info = None
        if supervisor.activity == Activity.ASSIST and assist is not None:
            info = AssistInfo(assist.started, assist.path.duration, assist.tracking_error_m)
        return Snapshot(
            seq=seq,
            time=backend.clock(),
            pid=os.getpid(),
            state=pack_state(backend.manager.state),
            rx_errors=pack_rx_errors(backend.hardware.client.rx_errors),
            mode=supervisor.mode.value,
            activity=supervisor.activity.value,
            holding_tool=supervisor.holding_tool,
            fault=supervisor.fault,
            pending_plan=supervisor.pending_plan is not None,
            enable_pending=supervisor.enable_pending,
            assist=info,
            last_result=supervisor.last_result,
            lateness_s=tuple(stats.samples()),
            overruns=stats.overruns,
            cycles=stats.cycles,
            feedback_age_max_s=backend.hardware.feedback_age_max_s,
            events=events,
            events_reset=reset,
            clearance=supervisor.clearance_report,
        )


def new_events(events: list[Event], last: int | None) -> tuple[tuple[Event, ...], bool]:
    """The events after number ``last`` (`Event.seq`) and whether the list starts over:
    the supervisor keeps a bounded deque, so events after ``last`` may have been pushed
    out, and then the reader is given the whole list anew."""
    if last is None or (events and events[0].seq > last + 1):
        return tuple(events), True
    return tuple(e for e in events if e.seq > last), False


class Operations:
    """The commands the station may send, by name, each under the loop's lock."""

    def __init__(self, backend: Backend) -> None:
        self.backend = backend

    def run(self, op: str, args: tuple) -> Any:
        method: Callable[..., Any] | None = getattr(self, f"op_{op}", None)
        if method is None:
            raise ValueError(f"unknown loop command {op!r}")
        return method(*args)

    def op_ping(self) -> float:
        return self.backend.clock()

    def op_enable(self) -> float:
        """Only asks: the station waits for the result in the snapshots, so a slow enable
        never holds the connection (and a stop behind it) for seconds."""
        backend = self.backend
        with backend.manager.lock:
            backend.supervisor.enable()
            return backend.clock()

    def op_stop(self, reason: str) -> float:
        self.backend.stop(reason)
        return self.backend.clock()

    def op_estop(self) -> float:
        self.backend.estop()
        return self.backend.clock()

    def op_set_mode(self, mode: str) -> None:
        self.backend.set_mode(Mode(mode))

    def op_set_tool_possession(self, holding_tool: bool) -> None:
        self.backend.set_tool_possession(bool(holding_tool))

    def op_teleop(self, velocities: tuple[float, ...], jaw: int, tool: int) -> None:
        self.backend.teleop(velocities, ValveCommand(jaw), ValveCommand(tool))

    def op_store_plan(self, plan: Any) -> None:
        backend = self.backend
        with backend.manager.lock:
            backend.supervisor.store_plan(plan)

    def op_forget_plan(self) -> None:
        self.backend.forget_plan()

    def op_go(self) -> PlanInfo:
        return PlanInfo(self.backend.go().duration_s)


class LoopServer:
    """Listens on ``address`` for the station; serves one connection at a time."""

    def __init__(self, backend: Backend, address: str, authkey: bytes, config: LoopConfig) -> None:
        self.backend, self.address, self.config = backend, address, config
        self.operations = Operations(backend)
        _claim(address)
        self.listener = Listener(address, family="AF_UNIX", authkey=authkey)
        os.chmod(address, 0o600)
        self._closing = threading.Event()
        self._current: Connection | None = None
        self._lock = threading.Lock()
        self._seq = 0
        self.connections = 0

    def start(self) -> None:
        threading.Thread(target=self._accept_forever, name="loop-ipc-accept", daemon=True).start()

    def close(self) -> None:
        self._closing.set()
        # A blocked accept() does not see its socket closed: a connection wakes it.
        with contextlib.suppress(OSError), socket.socket(socket.AF_UNIX) as wake:
            wake.connect(self.address)
        with contextlib.suppress(OSError):
            self.listener.close()
        with self._lock:
            if self._current is not None:
                hang_up(self._current)
        with contextlib.suppress(OSError):
            os.unlink(self.address)

    def _accept_forever(self) -> None:
        while not self._closing.is_set():
            try:
                conn = self.listener.accept()
            except Exception as exc:  # a failed handshake must not end the accepting
                if self._closing.is_set():
                    return
                log.warning("a connection to the loop's socket was refused: %r", exc)
                continue
            with self._lock:
                old, self._current = self._current, conn
            if old is not None:
                hang_up(old)
                self.backend.stop("another operator station connected")
            self.connections += 1
            log.info("operator station connected")
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: Connection) -> None:
        send_lock = threading.Lock()
        stop = threading.Event()
        publisher = threading.Thread(
            target=self._publish, args=(conn, send_lock, stop), name="loop-ipc-state", daemon=True
        )
        publisher.start()
        why = self._read(conn, send_lock)
        stop.set()
        with contextlib.suppress(OSError):
            conn.close()
        if self._closing.is_set():
            return
        with self._lock:
            replaced = self._current is not conn
            if not replaced:
                self._current = None
        if not replaced:
            log.warning("operator station gone (%s): holding, waiting for a station", why)
            self.backend.stop(f"the operator station is gone ({why})")

    def _read(self, conn: Connection, send_lock: threading.Lock) -> str:
        """Commands until the station goes; why it went."""
        timeout = self.config.station_timeout_s
        while True:
            try:
                if not conn.poll(timeout):
                    return f"no heartbeat for {timeout:g} s"
                message = conn.recv()
            except (EOFError, OSError):
                return "its connection closed"
            if message[0] != "call":
                continue
            _, ident, op, args, expires = message
            try:
                if op not in ALWAYS and time.monotonic() > expires:
                    raise NotReady(f"{op} arrived after the station had given up on it")
                result = self.operations.run(op, args)
                # With the number of the last snapshot begun: the next one shows the change.
                reply = ("reply", ident, "ok", result, self._seq)
            except Exception as exc:
                reply = error_reply(ident, exc)
            try:
                with send_lock:
                    conn.send(reply)
            except (OSError, ValueError):
                return "its connection closed"

    def _publish(self, conn: Connection, send_lock: threading.Lock, stop: threading.Event) -> None:
        period = 1.0 / self.config.publish_rate_hz
        last: int | None = None  # the last event sent, by number
        next_at = time.monotonic()
        while not stop.is_set():
            self._seq += 1
            snapshot = take_snapshot(self.backend, self._seq, last)
            if snapshot.events:
                last = snapshot.events[-1].seq
            elif snapshot.events_reset:
                last = 0
            try:
                with send_lock:
                    conn.send(("state", snapshot))
            except (OSError, ValueError):
                return
            next_at += period
            stop.wait(max(0.0, next_at - time.monotonic()))
            next_at = max(next_at, time.monotonic() - period)


def hang_up(conn: Connection) -> None:
    """Close ``conn`` so that a thread blocked reading it wakes up (a plain close does
    not wake a poll on Linux; a shutdown of the socket does)."""
    with contextlib.suppress(OSError):
        socket.socket(fileno=os.dup(conn.fileno())).shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        conn.close()


def _claim(address: str) -> None:
    """Take over a socket file a dead loop left behind; refuse one a live loop serves."""
    if not os.path.exists(address):
        return
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(address)
    except OSError:
        os.unlink(address)
        return
    finally:
        probe.close()
    raise OSError(f"another control loop is serving {address}")
