"""The paper's Table 3 from trial records: mean step times by mode, reduction, paired t-test.

The paper's subjects each did every set in both modes and compared the modes with a paired
t-test (alpha = 0.05). So the unit here is the pair: an (operator, set) with a complete
trial in each mode. Means, reductions and the test all use the same pairs, so the three
columns describe the same runs. A pair with a trial done twice in one mode (a rerun after
a mistake) uses the later complete one; aborted and running trials never count.

The reduction is that of the means, ``(mean_conv - mean_assisted) / mean_conv``: it
reproduces the paper's per-step figures, and its total row once the conventional total
is taken as the sum of the step means (130.92 s; the paper prints 130.33, which does not
add up, while 22.41 % follows from 130.92).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

from .store import STEPS, Trial

ALPHA = 0.05
ROWS = (*STEPS, "total")
MIN_PAIRS = 2  # a paired t-test has n - 1 degrees of freedom


@dataclass(frozen=True)
class StepRow:
    """One row of Table 3; times in s, None where there is nothing to compute."""

    step: str
    mean_conventional_s: float | None
    mean_assisted_s: float | None
    reduction_pct: float | None
    t: float | None
    p: float | None
    significant: bool | None
    n_pairs: int
    note: str | None = None


@dataclass(frozen=True)
class Table3:
    """Table 3 and what went into it."""

    rows: tuple[StepRow, ...]
    pairs: tuple[tuple[str, int], ...]
    unpaired: int  # complete trials whose (operator, set) lacks the other mode
    superseded: int  # complete trials replaced by a later one of the same pair and mode
    note: str | None
    alpha: float = ALPHA

    @property
    def n_pairs(self) -> int:
        return len(self.pairs)

    def row(self, step: str) -> StepRow:
        return next(row for row in self.rows if row.step == step)

    def to_dict(self) -> dict:
        out = asdict(self) | {"n_pairs": self.n_pairs}
        out["rows"] = [asdict(row) for row in self.rows]  # JSON arrays, here as in the answer
        out["pairs"] = [{"operator": o, "set_index": s} for o, s in self.pairs]
        return out


def select_pairs(trials: Iterable[Trial]) -> tuple[list[tuple[Trial, Trial]], int, int]:
    """(conventional, assisted) per complete pair, sorted by operator and set; and the
    counts of unpaired and superseded complete trials."""
    latest: dict[tuple[str, int, str], Trial] = {}
    superseded = 0
    for trial in sorted(trials, key=lambda t: (t.started_at, t.id or 0)):
        if trial.status != "complete":
            continue
        key = (trial.operator, trial.set_index, trial.mode)
        superseded += key in latest
        latest[key] = trial
    pairs, unpaired = [], 0
    for operator, set_index in sorted({(o, s) for o, s, _ in latest}):
        conventional = latest.get((operator, set_index, "conventional"))
        assisted = latest.get((operator, set_index, "assisted"))
        if conventional is not None and assisted is not None:
            pairs.append((conventional, assisted))
        else:
            unpaired += 1
    return pairs, unpaired, superseded


def pair_times(pairs: list[tuple[Trial, Trial]], step: str) -> tuple[np.ndarray, np.ndarray]:
    """The step's times (s) of the conventional and the assisted trial of each pair."""

    def time_of(trial: Trial) -> float:
        value = trial.total_s if step == "total" else trial.durations()[step]
        assert value is not None  # complete trials have every step
        return value

    conventional = np.array([time_of(c) for c, _ in pairs], dtype=float)
    assisted = np.array([time_of(a) for _, a in pairs], dtype=float)
    return conventional, assisted


def table3(trials: Iterable[Trial], alpha: float = ALPHA) -> Table3:
    """Per step and the total: means by mode, reduction %, paired t-test over the pairs."""
    pairs, unpaired, superseded = select_pairs(trials)
    rows = tuple(_row(step, *pair_times(pairs, step), alpha) for step in ROWS)
    note = None
    if len(pairs) < MIN_PAIRS:
        note = (
            f"the paired t-test needs at least {MIN_PAIRS} (operator, set) pairs complete in "
            f"both modes; there {'is' if len(pairs) == 1 else 'are'} {len(pairs)}: p is not given"
        )
    keys = tuple((c.operator, c.set_index) for c, _ in pairs)
    return Table3(rows, keys, unpaired, superseded, note, alpha)


def _row(step: str, conventional: np.ndarray, assisted: np.ndarray, alpha: float) -> StepRow:
    n = len(conventional)
    if n == 0:
        return StepRow(step, None, None, None, None, None, None, 0, "no complete pairs")
    mean_c, mean_a = float(np.mean(conventional)), float(np.mean(assisted))
    reduction = 100.0 * (mean_c - mean_a) / mean_c if mean_c > 0.0 else None
    if n < MIN_PAIRS:
        return StepRow(step, mean_c, mean_a, reduction, None, None, None, n, "one pair: no test")
    differences = conventional - assisted
    if np.all(differences == differences[0]):
        # ttest_rel would divide by a zero spread and answer nan.
        note = "every pair differs by the same time: the t-test is undefined"
        return StepRow(step, mean_c, mean_a, reduction, None, None, None, n, note)
    result = stats.ttest_rel(conventional, assisted)
    t, p = float(result.statistic), float(result.pvalue)
    return StepRow(step, mean_c, mean_a, reduction, t, p, p < alpha, n)


def format_table3(table: Table3) -> str:
    """Table 3 as text, in the paper's layout (step, conventional, assisted, reduction, p)."""
    alpha = f"{table.alpha:g}"
    lines = [
        f"Mean step times (s) over {table.n_pairs} (operator, set) pairs; "
        f"paired t-test, alpha = {alpha}",
        "",
        f"{'step':<12} {'conventional':>12} {'assisted':>10} {'reduction':>10} {'p':>9}",
    ]
    for row in table.rows:
        mark = " *" if row.significant else ""
        lines.append(
            f"{row.step:<12} {_num(row.mean_conventional_s):>12} {_num(row.mean_assisted_s):>10}"
            f" {_pct(row.reduction_pct):>10} {format_p(row.p):>9}{mark}"
        )
    lines.append("")
    lines.append(f"* p < {alpha}")
    if table.note:
        lines.append(f"note: {table.note}")
    for row in table.rows:
        if row.note and table.n_pairs >= MIN_PAIRS:
            lines.append(f"note: {row.step}: {row.note}")
    if table.unpaired or table.superseded:
        lines.append(
            f"left out: {table.unpaired} complete trial(s) without the other mode, "
            f"{table.superseded} superseded by a later run of the same pair and mode"
        )
    return "\n".join(lines)


def format_p(p: float | None) -> str:
    if p is None:
        return "-"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def _num(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.2f}"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} %"
