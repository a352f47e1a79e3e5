"""The fault suite's report: a text table for people, JSON for tools and CI."""

from __future__ import annotations

import json
import math
from typing import Any

from .cases import MOTION_TOLERANCE_RAD, Case

COLUMNS = ("case", "result", "time ms", "budget ms", "wrong", "motion rad", "safe reaction")


def _number(value: float | None, digits: int = 0) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _row(case: Case) -> tuple[str, ...]:
    r = case.result
    if r is None:
        return (case.name, "not run", "-", "-", "-", "-", case.expected)
    over = " (over)" if r.within_budget is False else ""
    motion = "-" if r.motion_after_stop_rad is None else f"{r.motion_after_stop_rad:.1e}"
    return (
        case.name,
        "pass" if r.passed else "FAIL",
        _number(r.time_to_safe_ms, 1) + over,
        _number(r.budget_ms),
        "-" if r.wrong_frames_accepted is None else str(r.wrong_frames_accepted),
        motion,
        case.expected,
    )


def table(cases: list[Case]) -> str:
    """The table, then what each case injected and what it noted."""
    rows = [COLUMNS, *(_row(c) for c in cases)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS) - 1)]
    lines = [
        "  ".join(v.ljust(w) for v, w in zip(row, widths, strict=False)) + "  " + row[-1]
        for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * len(COLUMNS[-1]))
    passed = sum(bool(c.result and c.result.passed) for c in cases)
    lines += [
        "",
        f"{passed} of {len(cases)} cases passed; motion tolerance "
        f"{MOTION_TOLERANCE_RAD:g} rad; times on the emulator's clock",
        "",
    ]
    for case in cases:
        detail = case.result.detail if case.result else "not run"
        lines.append(f"{case.name}: {case.fault}")
        lines.append(f"    {detail or 'as expected'}")
    return "\n".join(lines)


def as_json(cases: list[Case]) -> dict[str, Any]:
    def one(case: Case) -> dict[str, Any]:
        r = case.result
        out = {
            "name": case.name,
            "fault": case.fault,
            "expected": case.expected,
            "rig": case.rig,
            "quick": case.quick,
        }
        if r is not None:
            out |= {
                "passed": r.passed,
                "time_to_safe_ms": r.time_to_safe_ms,
                "budget_ms": r.budget_ms,
                "within_budget": r.within_budget,
                "wrong_frames_accepted": r.wrong_frames_accepted,
                "motion_after_stop_rad": r.motion_after_stop_rad,
                "detail": r.detail,
            }
        return out

    return {
        "passed": all(c.result is not None and c.result.passed for c in cases),
        "motion_tolerance_rad": MOTION_TOLERANCE_RAD,
        "cases": [one(c) for c in cases],
    }


def write_json(cases: list[Case], path: str) -> None:
    with open(path, "w", encoding="utf-8") as out:
        json.dump(as_json(cases), out, indent=2, allow_nan=False)
        out.write("\n")
