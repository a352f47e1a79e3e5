"""CPU of the rig's processes, from /proc: what each program (with every process it
started, such as the emulator's camera process) takes of one core over a window."""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

from ..processes import Rig

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _table() -> dict[int, tuple[int, float]]:
    """Every process: pid -> (parent pid, user + system CPU time so far, s)."""
    table = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            table[int(stat.parent.name)] = (
                int(fields[1]),
                (int(fields[11]) + int(fields[12])) * TICK_S,
            )
    return table


def process_tree(pid: int, table: dict[int, tuple[int, float]] | None = None) -> list[int]:
    """``pid`` and its descendants that still run."""
    table = _table() if table is None else table
    children: dict[int, list[int]] = {}
    for child, (parent, _) in table.items():
        children.setdefault(parent, []).append(child)
    found, queue = [], [pid]
    while queue:
        this = queue.pop()
        if this in table:
            found.append(this)
        queue.extend(children.get(this, []))
    return found


def tree_cpu_s(pid: int, table: dict[int, tuple[int, float]] | None = None) -> float:
    """CPU time of ``pid`` and of its descendants that still run, s."""
    table = _table() if table is None else table
    return sum(table[this][1] for this in process_tree(pid, table))


def rig_cpu_percent(rig: Rig, seconds: float) -> dict[str, float]:
    """Percent of one core per program of ``rig`` over ``seconds``, and their "total"."""

    def sample() -> dict[str, float]:
        table = _table()
        return {name: tree_cpu_s(p.pid, table) for name, p in rig.processes.items()}

    before, start = sample(), time.monotonic()
    time.sleep(seconds)
    after, span = sample(), time.monotonic() - start
    shares = {name: round(100.0 * (after[name] - before[name]) / span, 1) for name in before}
    shares["total"] = round(sum(shares.values()), 1)
    return shares
