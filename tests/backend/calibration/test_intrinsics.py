"""Intrinsics and the stereo pair from synthetic views against the configured truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.calibration import CalibrationError
from backend.calibration.intrinsics import (
    MIN_STEREO_VIEWS,
    MIN_VIEWS,
    calibrate_camera,
    calibrate_stereo,
)

FOCAL_PCT = 0.3
PRINCIPAL_PX = 1.0
K1 = 0.01
STEREO_MM = 2.0
STEREO_DEG = 0.1
SIZE = (640, 480)


@pytest.fixture(scope="module")
def solved(board_views):
    left = calibrate_camera([v[0] for v in board_views], SIZE, name="left")
    right = calibrate_camera([v[1] for v in board_views], SIZE, name="right")
    return left, right, calibrate_stereo(board_views, left, right, refine=True)


def test_each_camera_s_intrinsics_are_recovered(solved, truth):
    stereo = solved[2]
    for result, camera in ((stereo.left, truth.left), (stereo.right, truth.right)):
        assert abs(result.K[0, 0] / camera.fx - 1) * 100 < FOCAL_PCT
        assert abs(result.K[1, 1] / camera.fy - 1) * 100 < FOCAL_PCT
        assert abs(result.K[0, 2] - camera.cx) < PRINCIPAL_PX
        assert abs(result.K[1, 2] - camera.cy) < PRINCIPAL_PX
        assert abs(result.dist[0] - camera.distortion[0]) < K1
        assert result.rms_px < 0.3
        assert len(result.view_rms_px) == len(result.views)


def test_the_stereo_extrinsics_are_recovered(solved, truth):
    stereo = solved[2]
    T = np.linalg.inv(truth.right.T_base_camera()) @ truth.left.T_base_camera()
    assert np.linalg.norm(stereo.T - T[:3, 3]) * 1000 < STEREO_MM
    turn = Rotation.from_matrix(stereo.R @ T[:3, :3].T).magnitude()
    assert np.degrees(turn) < STEREO_DEG


def test_a_mis_detected_corner_is_left_out(board_views, truth):
    views = list(board_views)
    first = next(i for i, v in enumerate(views) if v[0] is not None)
    bad = views[first][0]
    pixels = bad.pixels.copy()
    pixels[0] += 6.0  # a corner 8.5 px off: a blurred or half-hidden one
    views[first] = (type(bad)(bad.ids, pixels, bad.points_m, bad.full), views[first][1])
    result = calibrate_camera([v[0] for v in views], SIZE, name="left")
    assert result.outliers >= 1
    assert result.rms_px < 0.3


def test_too_few_views_say_how_many_are_needed(board_views):
    few = [v[0] for v in board_views if v[0] is not None][: MIN_VIEWS - 1]
    with pytest.raises(CalibrationError, match=f"at least {MIN_VIEWS} are needed"):
        calibrate_camera(few, SIZE, name="left")


def test_a_board_never_fully_seen_is_refused(board_views):
    partial = []
    for view in (v[0] for v in board_views if v[0] is not None):
        keep = slice(0, view.count - 2)
        partial.append(type(view)(view.ids[keep], view.pixels[keep], view.points_m[keep], False))
    with pytest.raises(CalibrationError, match="never fully seen"):
        calibrate_camera(partial, SIZE, name="left")


def test_too_few_common_views_for_the_pair_are_refused(solved, board_views):
    left, right, _ = solved
    apart = [(a, None) for a, _ in board_views]
    apart[: MIN_STEREO_VIEWS - 1] = board_views[: MIN_STEREO_VIEWS - 1]
    with pytest.raises(CalibrationError, match=f"at least {MIN_STEREO_VIEWS} are needed"):
        calibrate_stereo(apart, left, right)
