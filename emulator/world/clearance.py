"""`Clearances`: which pairs of solids can have come near since their distance was last
measured, without touching every pair on every step.

Each pair keeps what is left of its clearance beyond the contact tolerance, ``left``:
its distance then, less the tolerance, less the most its solids can have moved towards
each other since, ``sum_k radius_k * |input_k - then_k|`` (the inputs: joint angles,
finger travel, tool opening; the radii from `ArmChain.sweep_radii`). A pair is due for a
query once nothing is left. A touching pair has nothing left: it is due whenever one of
its solids moves, and only then (a tool at rest on its bucket's floor keeps its distance).

Charging each step to every pair costs a few vector operations on a few hundred pairs;
most steps need none of it. The motion is added up, and charged only when it could have
used up some pair's clearance or moves an input a touching pair depends on. The first is
a scalar test: with ``hazard_k`` the largest ``radius_k / left`` of any pair, no clearance
is used up while ``sum_k hazard_k * moved_k < 1`` (each pair's use is its clearance times
at most that sum). A still arm costs nothing, a swinging one that test most steps.
"""

from __future__ import annotations

import math

import numpy as np

AHEAD_STEPS = 20
"""A query of some pairs also queries those this many steps like the last from due: the
link poses, most of a query's cost, are then computed once for them all."""
NONE_DUE = np.empty(0, dtype=int)
DISTANCE_ERROR_M = 1e-5
"""Taken off every clearance: coal's distances are exact to its GJK and EPA tolerances
(1e-6, relative to the solids' size), and a bound met exactly must still count as used."""


class Clearances:
    """The clearances left of ``n_pairs`` pairs over ``n_inputs`` inputs (see above)."""

    def __init__(self, n_pairs: int, n_inputs: int, tolerance_m: float) -> None:
        self.tolerance_m = tolerance_m
        self.left = np.full(n_pairs, -np.inf)
        """Per pair, m; -inf: its distance is unknown."""
        self._radii = np.zeros((n_pairs, n_inputs))
        self._radii_by_input = self._radii.T.copy()
        self._moving = np.zeros(n_pairs, dtype=bool)
        self._moved = [0.0] * n_inputs
        """The inputs' motion since the clearances were last charged with it."""
        self._hazard = [math.inf] * n_inputs
        """Per input, the largest radius / clearance left of a pair with some left."""
        self._used = math.inf
        """The share of the smallest clearance the motion since may have used (inf: some
        pair's distance is unknown)."""
        self._touching_inputs: frozenset[int] = frozenset()
        """The inputs that move a pair with nothing left (only a query changes them)."""
        self._reviewed = False
        self._touching_known = False

    def set_radii(self, radii: np.ndarray) -> None:
        """New sweep radii, per pair and input: the motion so far is charged at the old."""
        self._charge()
        self._radii = radii
        self._radii_by_input = np.ascontiguousarray(radii.T)
        self._moving = radii.any(axis=1)
        self._reviewed = self._touching_known = False

    def forget(self, pairs: np.ndarray | slice = slice(None)) -> None:
        """These pairs' distances are unknown from now on."""
        self.left[pairs] = -np.inf
        self._reviewed = self._touching_known = False

    def measured(self, pair: int, distance_m: float) -> None:
        self.left[pair] = max(distance_m - self.tolerance_m - DISTANCE_ERROR_M, 0.0)
        self._reviewed = self._touching_known = False

    def park(self, pairs: np.ndarray) -> None:
        """Never due until forgotten (what they are does not matter meanwhile)."""
        self.left[pairs] = np.inf
        self._reviewed = self._touching_known = False

    def due(self, step: list[float]) -> np.ndarray:
        """The pairs to query after the inputs moved by ``step`` (absolute, per input):
        those with no clearance left."""
        if not self._reviewed:
            self._review()
        hazard, moved, touching = self._hazard, self._moved, self._touching_inputs
        used, pressed = self._used, False
        for k, s in enumerate(step):
            if s:
                moved[k] += s
                used += hazard[k] * s
                pressed = pressed or k in touching
        self._used = used
        if used < 1.0 and not pressed:
            return NONE_DUE
        self._charge()
        due = self.left < 0.0
        if due.any():  # the link poses will be needed: query those due soon with them
            due |= self.left < AHEAD_STEPS * (np.array(step) @ self._radii_by_input)
        return np.flatnonzero(due)

    def _charge(self) -> None:
        if any(self._moved):
            self.left -= np.array(self._moved) @ self._radii_by_input
            self._moved = [0.0] * len(self._moved)
            self._reviewed = False
        self._used = 0.0

    def _review(self) -> None:
        """Recount the hazards, and what moves the touching pairs."""
        left = self.left
        if left.min() == -math.inf:  # charge and query at once, and review after the query
            self._used = math.inf
            return
        some = left > 0.0
        inverse = np.divide(1.0, left, out=np.zeros_like(left), where=some)
        # Reduced along the pairs, contiguous in the transposed copy: three times faster.
        self._hazard = (self._radii_by_input * inverse).max(axis=1).tolist()
        if not self._touching_known:
            touching = ~some & self._moving
            moving = self._radii[touching].any(axis=0) if touching.any() else []
            self._touching_inputs = frozenset(np.flatnonzero(moving).tolist())
            self._touching_known = True
        moved = zip(self._hazard, self._moved, strict=True)
        self._used = sum(h * m for h, m in moved if m)
        self._reviewed = True
