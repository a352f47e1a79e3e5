"""The path check: does a joint path keep the arm clear, all the way, not just at its rows?

The path is straight in joint space between its rows. From a measured posture, every
pair's distance can shrink at most by its relative travel (`sweep.py`: per joint
|dq_i| times a bound on the distance from that joint's axis), so the path is proven clear
until, for some pair, the travel since the posture has used up its distance less the
margin. The check jumps there (between rows where need be), measures again, and repeats:
far from everything it takes a few long steps, near something many short ones.

The verdict is conservative: a passed path keeps every counted pair at least its margin
apart everywhere on it (up to coal's tolerance, ~1e-6 m); a posture is refused once a
pair there comes within `resolution_m` of its margin, where the next step would be
shorter than the resolution. A refusal therefore shows a clearance below the margin +
resolution_m, which can be a little above the margin itself.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .exemption import Exemption
from .results import PathVerdict

if TYPE_CHECKING:
    from .model import CollisionModel

RESOLUTION_M = 0.001
"""The shortest travel a step is allowed, and so how close to the margin a path may come
before it is refused (see the module docstring)."""
EXACT_BAND_M = 0.05
"""Pairs whose lower bound is within this of their margin are measured by coal at each
step: the bound (up to ~25 mm short for a thin solid) would shorten the steps."""
FIRST_WINDOW_ROWS = 16  # rows searched ahead for the end of a step, doubled as needed


def _validated(q_rows, times, n: int) -> tuple[np.ndarray, np.ndarray]:
    rows = np.asarray(q_rows, dtype=float)
    clock = np.asarray(times, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != n or len(rows) == 0:
        raise ValueError(f"q_rows must be (rows, {n}) joint angles, got shape {rows.shape}")
    if clock.shape != (len(rows),):
        raise ValueError(f"times must have one entry per row ({len(rows)}), got {clock.shape}")
    if not (np.all(np.isfinite(rows)) and np.all(np.isfinite(clock))):
        raise ValueError("q_rows and times must be finite")
    if np.any(np.diff(clock) < 0.0):
        raise ValueError("times must not decrease")
    return rows, clock


def travel_along(rows: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(rows, groups): each travel group's bound on the relative travel of its pairs'
    solids from the first row to each row, m (`CollisionModel.travel_groups`)."""
    steps = np.abs(np.diff(rows, axis=0)) @ weights.T
    return np.concatenate([np.zeros((1, weights.shape[0])), np.cumsum(steps, axis=0)])


def _at(values: np.ndarray, s: float) -> np.ndarray:
    """Linear interpolation of rows at fractional row position s."""
    j = min(int(s), len(values) - 2)
    if j < 0:
        return values[0]
    return values[j] + (s - j) * (values[j + 1] - values[j])


def next_position(travel: np.ndarray, s: float, allowance: np.ndarray) -> float:
    """The furthest row position from s up to which no group travels more than its
    allowance (m): where the first group's travel reaches it, or the last row."""
    last = len(travel) - 1
    j = int(s)
    if j >= last:
        return float(last)
    target = _at(travel, s) + allowance
    window = FIRST_WINDOW_ROWS
    while True:
        over = travel[j + 1 : j + 1 + window] > target
        if over.any():
            first = over.argmax(axis=0)  # per group: rows after j before it crosses
            groups = np.flatnonzero(over.any(axis=0))
            before = j + first[groups]  # the row before each crossing (j: the start)
            low, high = travel[before, groups], travel[before + 1, groups]
            crossings = before + (target[groups] - low) / (high - low)
            return float(max(min(crossings.min(), last), s))
        if j + window >= last:
            return float(last)
        window *= 2


def check_path(
    model: CollisionModel,
    q_rows,
    times,
    min_clearance_m: float,
    jaw_m: float = 0.0,
    *,
    self_clearance_m: float | None = None,
    exemption: Exemption | None = None,
    resolution_m: float = RESOLUTION_M,
) -> PathVerdict:
    """The verdict on a joint path (see the module docstring), the jaw held at `jaw_m`:
    obstacle pairs against `min_clearance_m`, pairs of arm solids against
    `self_clearance_m` (default: the same).

    An exempt pair (`Exemption`) counts at the measured postures only: while set aside it
    bounds the step by its distance to the margin, or by `resolution_m` once nearer.
    """
    if not resolution_m > 0.0:
        raise ValueError(f"resolution_m must be > 0 m, got {resolution_m!r}")
    rows, clock = _validated(q_rows, times, model.kinematics.n)
    if not model.pairs:
        return PathVerdict(True)
    own = min_clearance_m if self_clearance_m is None else self_clearance_m
    margins = np.where(model.with_obstacle, min_clearance_m, own)
    weights, group = model.travel_groups
    by_group = np.argsort(group, kind="stable")
    group_starts = np.flatnonzero(np.diff(group[by_group], prepend=-1))
    travel = travel_along(rows, weights)
    exact_below = margins + EXACT_BAND_M + resolution_m
    duration = clock[-1] - clock[0]
    last, s, postures = len(rows) - 1, 0.0, 0
    while True:
        bounds = model.pair_bounds(_at(rows, s), jaw_m, exact_below, exemption)
        postures += 1
        spare = bounds.values - margins
        counted = np.where(bounds.ignored, np.inf, spare)
        p = int(np.argmin(counted))
        if counted[p] < resolution_m:
            t = float(_at(clock, s))
            body, other = model.pairs[p]
            fraction = (t - clock[0]) / duration if duration > 0.0 else 0.0
            clearance_mm = float(bounds.values[p]) * 1000.0
            return PathVerdict(False, body, other, clearance_mm, t, float(fraction), postures)
        if s >= last:
            return PathVerdict(True, postures=postures)
        allowance = np.where(bounds.ignored, np.maximum(spare, resolution_m), spare)
        per_group = np.minimum.reduceat(allowance[by_group], group_starts)
        s = next_position(travel, s, per_group)
