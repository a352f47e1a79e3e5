"""The fault suite (`uw3hil faults`): each fault the rig can suffer, the safe reaction
it must provoke, and that reaction measured on real processes (docs/fault-suite.md).

Cases run in order, grouped by the rig they need (`rig.RIG_KINDS`); a rig is reused by
the cases of its group, so each case leaves it enabled-able (faults cleared), and is
replaced after a case that kills one of its processes or fails in a way that leaves its
state unknown.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterable

from .cases import CAN_CASES, Case, Inconclusive, Result
from .cases_backend import BACKEND_CASES
from .replay_case import REPLAY_CASE
from .rig import FaultRig, fault_rig, go_realtime

CASE_ATTEMPTS = 3
CASES: list[Case] = [*CAN_CASES, REPLAY_CASE, *BACKEND_CASES]


def select(quick: bool = False, only: Iterable[str] = ()) -> list[Case]:
    """The cases to run, in suite order; ValueError naming an unknown case."""
    only = list(only)
    names = [c.name for c in CASES]
    unknown = [n for n in only if n not in names]
    if unknown:
        raise ValueError(f"unknown case {', '.join(unknown)}; the cases: {', '.join(names)}")
    if only:
        return [c for c in CASES if c.name in only]
    return [c for c in CASES if c.quick or not quick]


def run_suite(cases: list[Case], progress: Callable[[str], None]) -> list[Case]:
    """Run every case, each on a rig of its kind; a case that raises fails with the
    error as its detail, and the rig it ran on is not reused. An `Inconclusive` run (a
    load-induced stop came before the fault) is run again, up to `CASE_ATTEMPTS` times."""
    go_realtime()  # the waits and polls of the cases must not be starved either
    rigs = _Rigs(progress)
    try:
        for index, case in enumerate(cases, 1):
            progress(f"[{index}/{len(cases)}] {case.name}: {case.fault}")
            started = time.monotonic()
            for attempt in range(1, CASE_ATTEMPTS + 1):
                case.result = _attempt(case, rigs.get(case.rig), rigs)
                if case.result is not None:
                    break
                progress(f"    inconclusive (attempt {attempt}): the arm had stopped already")
            if case.result is None:
                case.result = Result(False, None, None, None, "inconclusive in every attempt")
            verdict = "passed" if case.result.passed else "FAILED"
            progress(f"    {verdict} in {time.monotonic() - started:.1f} s: {case.result.detail}")
    finally:
        rigs.close()
    return cases


def _attempt(case: Case, rig: FaultRig, rigs: _Rigs) -> Result | None:
    """One run of ``case``; None if inconclusive. Leaves the rig reusable or closes it."""
    reusable = not case.ends_rig
    try:
        return case.run(rig)
    except Inconclusive:
        return None
    except Exception as exc:  # a broken case must not hide the others
        reusable = False
        return Result(False, None, None, None, f"error: {exc}")
    finally:
        if reusable:
            with contextlib.suppress(Exception):
                rig.harness.clear()
        else:
            rigs.close()


class _Rigs:
    """The one rig up at a time, started when a case needs a kind that is not up."""

    def __init__(self, progress: Callable[[str], None]) -> None:
        self.progress = progress
        self.stack = contextlib.ExitStack()
        self.current: FaultRig | None = None

    def get(self, kind: str) -> FaultRig:
        if self.current is None or self.current.kind != kind:
            self.close()
            self.progress(f"    starting a {kind!r} rig")
            self.current = self.stack.enter_context(fault_rig(kind))
        return self.current

    def close(self) -> None:
        self.stack.close()
        self.current = None
