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

from .cases import CAN_CASES, Case, Result
from .cases_backend import BACKEND_CASES
from .cases_bus import BUS_CASES
from .cases_collision import COLLISION_CASES
from .replay_case import REPLAY_CASE
from .rig import FaultRig, Inconclusive, fault_rig, go_realtime

CASE_ATTEMPTS = 3
_CRASH = next(i for i, c in enumerate(BACKEND_CASES) if c.name == "backend-crash")
CASES: list[Case] = [
    *CAN_CASES,
    REPLAY_CASE,
    *BACKEND_CASES[:_CRASH],
    *BUS_CASES,  # on the same backend rig, before the crash ends it
    *BACKEND_CASES[_CRASH:],
    *COLLISION_CASES,
]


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
    load-induced stop came before the fault) is run again, up to `CASE_ATTEMPTS` times;
    a case with a fallback rig moves to it after one such run (and later cases too)."""
    go_realtime()  # the waits and polls of the cases must not be starved either
    rigs = _Rigs(progress)
    try:
        for index, case in enumerate(cases, 1):
            progress(f"[{index}/{len(cases)}] {case.name}: {case.fault}")
            started = time.monotonic()
            case.result = _run_case(case, rigs, progress)
            verdict = "passed" if case.result.passed else "FAILED"
            progress(f"    {verdict} in {time.monotonic() - started:.1f} s: {case.result.detail}")
    finally:
        rigs.close()
    return cases


def _run_case(case: Case, rigs: _Rigs, progress: Callable[[str], None]) -> Result:
    kind, why = case.rig, ""
    if case.fallback and case.rig in rigs.unusable:
        kind, why = case.fallback, rigs.unusable[case.rig]
    for attempt in range(1, CASE_ATTEMPTS + 1):
        result = _attempt(case, rigs.get(kind), rigs)
        if not isinstance(result, Inconclusive):
            if kind != case.rig:
                note = f"measured on a {kind!r} rig: the {case.rig!r} one could not hold the jog"
                result.detail = "; ".join(n for n in (result.detail, note, why[:160]) if n)
            return result
        progress(f"    inconclusive (attempt {attempt}): {str(result)[:200]}")
        if case.fallback and kind == case.rig:
            rigs.unusable[case.rig] = str(result)
            kind, why = case.fallback, str(result)
    return Result(False, None, None, None, f"inconclusive in every attempt: {result}")


def _attempt(case: Case, rig: FaultRig, rigs: _Rigs) -> Result | Inconclusive:
    """One run of ``case``; leaves the rig reusable, or closes it."""
    reusable = not case.ends_rig
    try:
        return case.run(rig)
    except Inconclusive as exc:
        return exc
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
        self.unusable: dict[str, str] = {}
        """Rig kinds that could not hold a jog this run, and why."""

    def get(self, kind: str) -> FaultRig:
        if self.current is None or self.current.kind != kind:
            self.close()
            self.progress(f"    starting a {kind!r} rig")
            self.current = self.stack.enter_context(fault_rig(kind))
        return self.current

    def close(self) -> None:
        self.stack.close()
        self.current = None
