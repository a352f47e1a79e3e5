"""The live collection's rule (a view when the board is fully seen, still and moved
enough), with scripted detections; and taking the first N hand-eye postures."""

from __future__ import annotations

import numpy as np

from backend.calibration.detect import Detection
from protocol.board import DEFAULT_BOARD
from rig.calibrate import session
from rig.calibrate.arm import posture_groups
from rig.calibrate.cli import _first


class Frames:
    def grab(self, after: float) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640, 3), np.uint8)


class Scripted:
    """Hands out one scripted detection pair per call (the left, the right: None)."""

    def __init__(self, shifts: list[float | None]) -> None:
        self.shifts = iter(shifts)

    def detect(self, image: np.ndarray) -> Detection | None:
        shift = next(self.shifts)
        if shift is None:
            return None
        points = DEFAULT_BOARD.corners_m()
        pixels = 100.0 + 500.0 * points[:, :2] + shift
        return Detection(np.arange(len(points)), pixels, points, True)


def test_a_view_is_taken_when_the_board_is_still_and_has_moved_enough(monkeypatch):
    monkeypatch.setattr(session, "LIVE_POLL_S", 0.0)
    # Left camera per frame (the right sees nothing): still at 0 -> taken; moving; still at
    # 10 px (too near the first); still at 60 px -> taken.
    left = [0.0, 0.1, 30.0, 10.0, 10.2, 60.0, 60.1]
    script = []
    for shift in left:
        script += [shift, None]
    views = session.live_views(Frames(), Scripted(script), 2, 40.0, 30.0, lambda _: None)
    taken = [pair[0].pixels[0, 0] - 100.0 - 500.0 * pair[0].points_m[0, 0] for pair in views.pairs]
    np.testing.assert_allclose(taken, [0.1, 60.1])
    assert views.size == (640, 480)


def test_the_first_postures_come_from_every_place_in_turn():
    groups = posture_groups()
    first = _first(groups, 7)
    assert [len(g) for g in first] == [3, 2, 2]
    for taken, group in zip(first, groups, strict=True):
        np.testing.assert_array_equal(taken[0], group[0])  # each place first
