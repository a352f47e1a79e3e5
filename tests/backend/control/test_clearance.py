"""The clearance guard's law on a one-dimensional world: a wall 1 m along joint 1."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from backend.control.clearance import ClearanceGuard

WALL_M = 1.0
SLOW_M, STOP_M, LOOKAHEAD_S = 0.15, 0.02, 0.1


@dataclass
class Pair:
    distance_m: float
    body_a: str = "tool"
    body_b: str = "wall"


def guard() -> ClearanceGuard:
    return ClearanceGuard(lambda q: Pair(WALL_M - q[0]), SLOW_M, STOP_M, LOOKAHEAD_S)


def velocity(v: float) -> np.ndarray:
    return np.array([v, 0.0, 0.0, 0.0, 0.0, 0.1 * v])


def test_far_from_the_wall_the_command_is_untouched() -> None:
    g = guard()
    out = g.limit(np.zeros(6), velocity(0.2))
    np.testing.assert_array_equal(out, velocity(0.2))
    assert g.scale == 1.0 and g.last.distance_m == pytest.approx(WALL_M)


# At 0.1 rad/s the arm travels 0.01 m (1 m per rad here) in the lookahead: gaps picked so
# that the looked-ahead gap is the stop distance, the midpoint and the slowdown distance.
@pytest.mark.parametrize(
    ("gap_m", "scale"), [(0.03, 0.0), (0.095, 0.5), (0.16, 1.0), (0.0625, 0.25)]
)
def test_toward_the_wall_the_command_scales_linearly_with_the_gap_ahead(
    gap_m: float, scale: float
) -> None:
    g = guard()
    out = g.limit(np.array([WALL_M - gap_m, 0, 0, 0, 0, 0]), velocity(0.1))
    assert g.scale == pytest.approx(scale)
    np.testing.assert_allclose(out, velocity(0.1) * scale, atol=1e-12)  # direction kept


def test_at_the_stop_distance_nothing_moves_toward_the_wall_but_backing_out_is_allowed() -> None:
    g = guard()
    q = np.array([WALL_M - STOP_M, 0, 0, 0, 0, 0])
    assert not g.limit(q, velocity(0.05)).any()
    np.testing.assert_array_equal(g.limit(q, velocity(-0.05)), velocity(-0.05))
    assert g.scale == 1.0


def test_a_faster_approach_is_slowed_sooner() -> None:
    q = np.array([WALL_M - 0.1, 0, 0, 0, 0, 0])
    slow, fast = guard(), guard()
    slow.limit(q, velocity(0.05))
    fast.limit(q, velocity(0.2))
    assert fast.scale < slow.scale < 1.0


def test_no_command_is_no_motion_and_reports_the_clearance() -> None:
    g = guard()
    out = g.limit(np.array([0.5, 0, 0, 0, 0, 0]), np.zeros(6))
    assert not out.any() and g.last.distance_m == pytest.approx(0.5)
