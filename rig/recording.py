"""Recording a rig run: its CAN traffic through python-can's loggers, and its events.

A `Recorder` writes one bus to several files at once (``can.log`` for candump, cantools
and `uw3hil replay`; ``can.asc`` for Vector tools), from one `can.Notifier` so every file
holds the same frames. An `EventLog` keeps what the rig did around the traffic (children
started and stopped, faults injected) as JSON lines stamped with the same wall clock the
CAN timestamps use, so the two can be read side by side.
"""

from __future__ import annotations

import json
import logging
import subprocess
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType
from typing import Any, Self, TextIO

import can

from protocol.bus import BusSpec, open_bus

log = logging.getLogger("uw3hil.recording")
ERROR_BACKOFF_S = 0.1
"""Pause after a failed receive, so a bus that went away is not polled in a tight loop."""


class _Tally(can.Listener):
    """Counts the frames and keeps the first receive error; handling errors here keeps
    the Notifier's thread alive (it would die with a traceback otherwise)."""

    def __init__(self) -> None:
        self.frames = 0
        self.error: Exception | None = None

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1

    def on_error(self, exc: Exception) -> None:
        if self.error is None:
            self.error = exc
            log.warning("recording: receive failed: %s", exc)
        time.sleep(ERROR_BACKOFF_S)


class Recorder:
    """Writes every frame of ``bus`` to each of ``paths``, whose suffixes pick python-can's
    writers (.log, .asc, .blf, .csv, ...), until `stop`; the caller keeps the bus."""

    def __init__(self, bus: can.BusABC, paths: Iterable[str | Path]) -> None:
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise ValueError("a Recorder needs at least one file to write")
        self._tally = _Tally()
        self._writers: list[can.Listener] = []
        try:
            for path in self.paths:
                self._writers.append(can.Logger(path))
            self._notifier = can.Notifier(bus, [*self._writers, self._tally], timeout=0.1)
        except BaseException:
            for writer in self._writers:
                writer.stop()
            raise
        self._stopped = False

    @property
    def frames(self) -> int:
        return self._tally.frames

    @property
    def error(self) -> Exception | None:
        """The first receive error, if the bus failed while recording."""
        return self._tally.error

    def stop(self) -> None:
        """Stop receiving, then flush and close every file (the Notifier stops them)."""
        if not self._stopped:
            self._stopped = True
            self._notifier.stop()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


class EventLog:
    """JSON lines, one per event: ``{"t": epoch s, "kind": ..., fields...}``; flushed
    line by line so a crashed run still leaves its events; safe from several threads."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: TextIO = self.path.open("a", encoding="utf-8")
        self._lock = threading.Lock()

    def write(self, kind: str, **fields: Any) -> None:
        line = json.dumps({"t": round(time.time(), 6), "kind": kind, **fields}, default=str)
        with self._lock:
            if not self._file.closed:
                self._file.write(line + "\n")
                self._file.flush()

    def close(self) -> None:
        with self._lock:
            self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def read_events(path: str | Path) -> list[dict[str, Any]]:
    with Path(path).open(encoding="utf-8") as lines:
        return [json.loads(line) for line in lines if line.strip()]


class RunRecording:
    """What `uw3hil sim --record DIR` keeps: DIR/can.log, DIR/can.asc, DIR/events.jsonl.

    The event log opens first, with the bus and ``fields`` (ports, faults injected); the
    CAN recording starts once the bus is up (`start_can`) and stops before the children
    do, so a bus server going away is not recorded as a receive error."""

    CAN_FILES = ("can.log", "can.asc")

    def __init__(self, directory: str | Path, spec: BusSpec, **fields: Any) -> None:
        self.directory, self.spec = Path(directory), spec
        self.directory.mkdir(parents=True, exist_ok=True)
        self.events = EventLog(self.directory / "events.jsonl")
        self.events.write("run_started", bus=spec.describe(), **fields)
        self._bus: can.BusABC | None = None
        self._recorder: Recorder | None = None

    def child_started(self, child: subprocess.Popen) -> None:
        self.events.write("child_started", name=_name(child), pid=child.pid, args=child.args[3:])

    def start_can(self) -> None:
        """Record the bus from now on, to every file of `CAN_FILES`."""
        spec = self.spec
        self._bus = open_bus(spec.interface, spec.channel, **dict(spec.options))
        self._recorder = Recorder(self._bus, [self.directory / f for f in self.CAN_FILES])
        self.events.write("recording_started", files=list(self.CAN_FILES))

    def stop_can(self) -> None:
        if self._recorder is not None:
            self._recorder.stop()
            self.events.write(
                "recording_stopped",
                frames=self._recorder.frames,
                error=None if self._recorder.error is None else str(self._recorder.error),
            )
            self._recorder = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def close(self, children: Iterable[subprocess.Popen] = ()) -> None:
        """Stops the CAN recording if still running, logs how each child ended, closes."""
        self.stop_can()
        for child in children:
            self.events.write("child_exited", name=_name(child), returncode=child.poll())
        self.events.write("run_ended")
        self.events.close()


def _name(child: subprocess.Popen) -> str:
    """``bus``, ``emulator``, ...: `spawn` runs ``python -m rig [-q] NAME ...``."""
    args = [a for a in child.args[3:] if a != "-q"]
    return str(args[0]) if args else str(child.args)
