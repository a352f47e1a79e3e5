"""The clearance guard's law on a one-dimensional world: a wall 1 m along joint 1, and
two arm solids a fixed 39 mm apart (as the fingers and the wrist are by design)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from backend.control.clearance import ClearanceGuard, Zone

WALL_M = 1.0
SLOW_M, STOP_M, LOOKAHEAD_S, CREEP = 0.15, 0.02, 0.1, 0.05
SELF_GAP_M = 0.039


@dataclass
class Pair:
    distance_m: float
    body: str
    other: str


def world(q: np.ndarray) -> list[Pair]:
    pairs = [Pair(SELF_GAP_M, "finger", "wrist")]  # never changes here
    if WALL_M - q[0] < SLOW_M + 0.05:
        pairs.append(Pair(WALL_M - q[0], "tool", "wall"))
    return pairs


def guard() -> ClearanceGuard:
    zones = Zone(SLOW_M, STOP_M, CREEP), Zone(0.04, 0.01, CREEP)
    return ClearanceGuard(world, frozenset({"wall"}), *zones, LOOKAHEAD_S)


def velocity(v: float) -> np.ndarray:
    return np.array([v, 0.0, 0.0, 0.0, 0.0, 0.1 * v])


def at_gap(gap_m: float) -> np.ndarray:
    return np.array([WALL_M - gap_m, 0, 0, 0, 0, 0])


def scaled_at(gap_m: float, scale: float) -> ClearanceGuard:
    """A guard that has just scaled a 0.1 rad/s approach at ``gap_m``, checked to have
    scaled it by ``scale``, its direction kept."""
    g = guard()
    out = g.limit(at_gap(gap_m), velocity(0.1))
    assert g.scale == pytest.approx(scale, abs=1e-12)
    np.testing.assert_allclose(out, velocity(0.1) * scale, atol=1e-12)
    return g


def test_far_from_the_wall_the_command_is_untouched() -> None:
    g = guard()
    out = g.limit(np.zeros(6), velocity(0.2))
    np.testing.assert_array_equal(out, velocity(0.2))
    assert g.scale == 1.0 and g.limited_by is None
    assert (g.nearest.body, g.nearest.other) == ("finger", "wrist")


# At 0.1 rad/s the arm travels 0.01 m (1 m per rad here) in the lookahead: gaps picked so
# that the looked-ahead gap is a quarter of the way out, the midpoint, the slowdown.
@pytest.mark.parametrize(("gap_m", "scale"), [(0.0625, 0.25), (0.095, 0.5), (0.16, 1.0)])
def test_toward_the_wall_the_command_scales_linearly_with_the_gap_ahead(
    gap_m: float, scale: float
) -> None:
    g = scaled_at(gap_m, scale)
    if scale < 1.0:
        assert g.limited_by.other == "wall"


# The looked-ahead gap 1 mm outside the stop, a micrometre outside it, a micrometre
# inside it, 5 mm inside it.
@pytest.mark.parametrize(
    ("gap_m", "scale"), [(0.031, CREEP), (0.030001, CREEP), (0.029999, 0.0), (0.025, 0.0)]
)
def test_near_the_stop_the_approach_creeps_until_it_reaches_it_and_then_stops(
    gap_m: float, scale: float
) -> None:
    g = scaled_at(gap_m, scale)
    looked_ahead_m = gap_m - 0.1 * LOOKAHEAD_S  # the 0.1 m/s approach, a look-ahead on
    assert (g.scale > 0.0) == (looked_ahead_m > STOP_M), g.scale


def test_a_nearer_pair_that_does_not_change_does_not_hide_the_wall() -> None:
    g = guard()
    g.limit(at_gap(0.095), velocity(0.1))
    assert g.nearest.other == "wrist"  # the nearest pair is the arm's own, unchanged
    assert g.scale == pytest.approx(0.5)  # yet the approach to the wall is slowed


def test_at_the_stop_distance_nothing_moves_toward_the_wall_but_backing_out_is_allowed() -> None:
    g = guard()
    assert not g.limit(at_gap(STOP_M), velocity(0.05)).any()
    np.testing.assert_array_equal(g.limit(at_gap(STOP_M), velocity(-0.05)), velocity(-0.05))
    assert g.scale == 1.0


def test_a_faster_approach_is_slowed_sooner() -> None:
    slow, fast = guard(), guard()
    slow.limit(at_gap(0.1), velocity(0.05))
    fast.limit(at_gap(0.1), velocity(0.2))
    assert fast.scale < slow.scale < 1.0


def test_no_command_is_no_motion() -> None:
    g = guard()
    assert not g.limit(at_gap(0.05), np.zeros(6)).any() and g.scale == 1.0
