"""Snapping taps to the image, on rendered frames of the default scene. Oracle: the scene's
own geometry (the tool's handle, a cylinder) projected by cv2.projectPoints (`rendered`)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from backend.vision.snap import DEFAULT_RADIUS_PX, snap, snap_corner, snap_edge

from . import rendered

SNAP_TOL_PX = 1.5  # a snapped point to the true silhouette line (measured: at most 1.2)
CORNER_TOL_PX = 0.5  # a snapped corner to the drawn one
INSIDE_PX = 2.0  # taps this far inside the bar from each silhouette line
ALONG = range(8, 21, 2)  # of the 29 samples end to end: the middle of the bar


def inward(axis: np.ndarray, line: np.ndarray, i: int) -> np.ndarray:
    """The unit image direction from the silhouette line's sample i towards the axis."""
    towards = axis[i] - line[i]
    return towards / np.linalg.norm(towards)


@pytest.mark.parametrize("side", rendered.SIDES)
def test_a_tap_inside_the_handle_snaps_onto_its_nearer_silhouette_line(backend, side):
    image = rendered.frames(backend)[side]
    axis, *lines = rendered.handle_lines(side)
    errors = []
    for line in lines:
        for i in ALONG:
            tap = line[i] + INSIDE_PX * inward(axis, line, i)
            snapped = snap_edge(image, tuple(tap))
            assert snapped is not None, f"no edge near {tap}"
            assert snapped.kind == "edge" and snapped.line is not None
            errors.append(rendered.distance_to_polyline(snapped.point, line))
            assert snapped.distance_px == pytest.approx(INSIDE_PX, abs=SNAP_TOL_PX)
    assert max(errors) < SNAP_TOL_PX, np.round(errors, 2)


@pytest.mark.parametrize("side", rendered.SIDES)
def test_nothing_strong_within_the_radius_gives_none(backend, side):
    image = rendered.frames(backend)[side]
    axis, *_ = rendered.handle_lines(side)
    # open water: above the scene in both views, and well away from the bucket
    for tap in [(40.0, 40.0), (600.0, 30.0), (320.0, 60.0)]:
        assert snap(image, tap) is None, tap
    # a tap on the handle does snap, with the same radius
    assert snap(image, tuple(axis[14]), DEFAULT_RADIUS_PX) is not None


def drawn_corner(noise_sigma: float = 2.5) -> tuple[np.ndarray, np.ndarray]:
    """A dark quadrilateral on a mid-grey ground with the sensor's noise, and its corner at
    (211.3, 143.7) px, the oracle. Drawn 8x larger without antialiasing and reduced by area
    averaging: pixel j then averages [j - 0.5, j + 0.5], drawn at 8 j + 3.5."""
    rng = np.random.default_rng(3)
    scale = 8
    big = np.full((300 * scale, 400 * scale, 3), (120, 140, 100), np.uint8)
    corner = np.array([211.3, 143.7])
    quad = np.array([corner, [330.0, 170.0], [300.0, 280.0], [190.0, 260.0]])
    drawn = np.round((quad * scale + (scale - 1) / 2) * 16).astype(np.int32)
    cv2.fillConvexPoly(big, drawn, (40, 50, 30), cv2.LINE_8, 4)
    image = cv2.resize(big, (400, 300), interpolation=cv2.INTER_AREA).astype(float)
    noisy = image + rng.normal(0.0, noise_sigma, image.shape)
    return np.clip(noisy, 0, 255).astype(np.uint8), corner


def test_a_tap_near_a_corner_snaps_onto_it():
    image, corner = drawn_corner()
    for offset in [(3.0, 2.0), (-4.0, 1.0), (2.0, -5.0)]:
        snapped = snap_corner(image, tuple(corner + offset))
        assert snapped is not None and snapped.kind == "corner" and snapped.line is None
        assert np.hypot(*(np.array(snapped.point) - corner)) < CORNER_TOL_PX
    # "auto" prefers a corner within half the radius, else the nearest edge
    assert snap(image, (corner[0] + 2.0, corner[1] + 2.0)).kind == "corner"
    along_edge = corner + 40.0 * (np.array([330.0, 170.0]) - corner) / 121.6 + (0.0, -3.0)
    assert snap(image, tuple(along_edge)).kind == "edge"
    assert snap_corner(image, tuple(along_edge)) is None


def test_a_snow_flake_is_no_corner():
    image, _ = drawn_corner()
    cv2.circle(image, (60, 60), 2, (230, 230, 230), -1, cv2.LINE_AA)
    assert snap_corner(image, (62.0, 61.0)) is None
    assert snap(image, (62.0, 61.0)) is None
