"""The running trial, with its step boundaries taken from the switch events (paper, Sec. 5).

The paper separates the cable gripping task's three steps by switch events: approaching
ends when the jaw opens, seizing when the jaw closes, displacing when the tool closes.
Here those are the accepted ``teleop`` commands that `Station.execute` passes on: the first
``jaw: "open"`` after the start, then the first ``jaw: "close"`` after that, then the first
``tool: "close"`` after that. The events a person makes on the page and the ones a script
makes over REST or the WebSocket are the same commands, so both are timed the same way.

Only the current step's event counts: a jaw close before the jaw has opened, a second
open, or a tool close while still seizing are ordinary tele-operation, not boundaries.
Refused commands never count: the arm did not do them.

`on_command` runs on the command path (the event loop, for WebSocket commands), so it
takes one lock and returns unless the command is a boundary; only a boundary writes.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

from ..errors import NotReady
from .store import MAX_NOTES_CHARS, STEPS, Trial, TrialStore, validate_trial

log = logging.getLogger("uw3hil.backend.trials")

# step -> (the teleop field of its switch event, the value that ends it)
SWITCH_EVENTS: dict[str, tuple[str, str]] = {
    "approaching": ("jaw", "open"),
    "seizing": ("jaw", "close"),
    "displacing": ("tool", "close"),
}
RESTART_NOTE = "aborted: the backend stopped while the trial ran"


class TrialRunning(NotReady):
    """A trial is already running: one at a time (HTTP 409)."""


class NoTrial(NotReady):
    """There is no running trial to abort (HTTP 409)."""


class TrialRecorder:
    """Times one trial at a time from the commands the station accepts. Thread-safe."""

    def __init__(self, store: TrialStore, clock: Callable[[], float] = time.time) -> None:
        self.store, self.clock = store, clock
        self._lock = threading.Lock()
        self._current: Trial | None = None
        self._step_started_at = 0.0
        # A trial left running by a backend that died was never timed to its end.
        for stale in store.list(status="running"):
            note = _join(stale.notes, RESTART_NOTE)
            store.update(replace(stale, status="aborted", notes=note))
            log.warning("trial %d was left running; marked aborted", stale.id)

    @property
    def current(self) -> Trial | None:
        with self._lock:
            return self._current

    def start(
        self, operator: str, set_index: int, mode: str, source: str = "page", notes: str = ""
    ) -> Trial:
        """Start timing a trial now; the approaching step begins at once."""
        with self._lock:
            if self._current is not None:
                raise TrialRunning(
                    f"trial {self._current.id} ({_label(self._current)}) is running: "
                    "abort it or finish the task before starting another"
                )
            now = self.clock()
            record = {
                "operator": operator,
                "set_index": set_index,
                "mode": mode,
                "source": source,
                "started_at": now,
                "status": "running",
                "notes": notes,
            }
            trial = self.store.insert(validate_trial(record))
            self._current, self._step_started_at = trial, now
        log.info("trial %d started: %s", trial.id, _label(trial))
        return trial

    def abort(self, reason: str = "aborted") -> Trial:
        """End the running trial without a result; its finished steps are kept."""
        with self._lock:
            trial = self._current
            if trial is None:
                raise NoTrial("no trial is running")
            ended_at = max(self.clock(), self._step_started_at)
            notes = _join(trial.notes, reason)
            ended = replace(trial, status="aborted", ended_at=ended_at, notes=notes)
            self.store.update(ended)
            self._current = None
        log.info("trial %d aborted: %s", ended.id, reason)
        return ended

    def on_command(
        self, command: str, params: Mapping[str, Any] | None, result: str, at: float
    ) -> Trial | None:
        """Note one command the station handled; the updated trial when it was a boundary.

        ``at`` is the epoch time the command took effect, s.
        """
        if command != "teleop" or result != "ok" or params is None:
            return None
        with self._lock:
            trial = self._current
            if trial is None or at < trial.started_at:
                return None
            step = current_step(trial)
            field, value = SWITCH_EVENTS[step]
            if params.get(field) != value:
                return None
            duration = max(0.0, at - self._step_started_at)
            changes: dict[str, Any] = {f"{step}_s": duration}
            if step == STEPS[-1]:
                changes |= {"status": "complete", "ended_at": at}
            updated = replace(trial, **changes)
            self.store.update(updated)
            self._current = None if updated.status == "complete" else updated
            self._step_started_at = at
        log.info("trial %d: %s ended after %.2f s", updated.id, step, duration)
        return updated


def current_step(trial: Trial) -> str:
    """The step a running trial is in: the first without a duration."""
    return next(step for step, value in trial.durations().items() if value is None)


def _label(trial: Trial) -> str:
    return f"{trial.operator}, set {trial.set_index}, {trial.mode}"


def _join(notes: str, more: str) -> str:
    joined = f"{notes}; {more}" if notes else more
    return joined[:MAX_NOTES_CHARS]  # a long reason must not make the trial unstorable
