"""The acceptance criterion: what is drawn lands where OpenCV projects it, corners included."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from emulator.render.projection import Lens, fold_radius
from emulator.render.underwater import UnderwaterLook

from .conftest import STRONG, Part, facing, opencv_project, point_at_pixel

CENTROID_TOLERANCE_PX = 0.5  # the acceptance criterion
PROJECTION_TOLERANCE_PX = 1e-9  # our plumb_bob against cv2.projectPoints: the same formula
MARKER_SIZE_M = 0.02
MARKER_RGB = (1.0, 0.0, 0.0)  # pure red on the plain blue-green water
MARKER_INSET_PX = 10.0  # marker centres this far inside the image border
MARKER_GRID = (7, 5)  # columns x rows, corners included
MIN_WEIGHT = 0.02  # a pixel with this much of the marker's red belongs to its blob


def marker_centres(calibration, depths=(0.8, 1.1, 1.4)) -> np.ndarray:
    """Base-frame points seen on a grid over the whole image, at depths taking turns."""
    us = np.linspace(MARKER_INSET_PX, calibration.width - 1 - MARKER_INSET_PX, MARKER_GRID[0])
    vs = np.linspace(MARKER_INSET_PX, calibration.height - 1 - MARKER_INSET_PX, MARKER_GRID[1])
    pixels = [(u, v) for v in vs for u in us]
    return np.array(
        [point_at_pixel(calibration, p, depths[i % len(depths)]) for i, p in enumerate(pixels)]
    )


def markers(calibration, centres, shape: str) -> list[Part]:
    """Small flat markers facing the camera: squares (plane) or thin discs (cylinder)."""
    size = (MARKER_SIZE_M,) * 2 if shape == "plane" else (MARKER_SIZE_M / 2, 0.002)
    return [
        Part(shape, size, facing(calibration, c), MARKER_RGB, f"m{i}")
        for i, c in enumerate(centres)
    ]


def blob_centroids(image: np.ndarray, background_bgr) -> np.ndarray:
    """Coverage-weighted centroids (N, 2) of the red blobs: red rises linearly with coverage."""
    red = image[:, :, 2].astype(float)
    weight = np.clip((red - background_bgr[2]) / (255.0 - background_bgr[2]), 0.0, 1.0)
    count, labels = cv2.connectedComponents((weight > MIN_WEIGHT).astype(np.uint8), connectivity=8)
    ys, xs = np.mgrid[: image.shape[0], : image.shape[1]]
    sums = [np.bincount(labels.ravel(), (weight * q).ravel(), count)[1:] for q in (1, xs, ys)]
    return np.column_stack([sums[1] / sums[0], sums[2] / sums[0]])  # label 0: background


def calibrations(rig_cameras):
    return {"left": rig_cameras.left, "right": rig_cameras.right, "strong": STRONG}


@pytest.mark.parametrize("camera", ["left", "right", "strong"])
@pytest.mark.parametrize("shape", ["plane", "cylinder"])
def test_markers_land_where_opencv_projects_them(renderer_cls, rig_cameras, camera, shape):
    calibration = calibrations(rig_cameras)[camera]
    renderer = renderer_cls(calibration, UnderwaterLook.plain())
    centres = marker_centres(calibration)
    expected = opencv_project(calibration, centres)
    image = renderer.render(markers(calibration, centres, shape), 0.0)
    found = blob_centroids(image, renderer.backdrop.background[0, 0].astype(float))
    assert len(found) == len(expected), "every marker must make exactly one blob"
    distance = np.linalg.norm(expected[:, None, :] - found[None, :, :], axis=2)
    nearest = distance.min(axis=1)
    worst = int(np.argmax(nearest))
    assert nearest.max() < CENTROID_TOLERANCE_PX, (
        f"marker at {expected[worst].round(2)} px is {nearest.max():.3f} px from its blob"
    )
    # the grid reaches the corners, where the distortion is largest
    assert expected[:, 0].min() < MARKER_INSET_PX + 1 and expected[:, 1].max() > (
        calibration.height - MARKER_INSET_PX - 2
    )


@pytest.mark.parametrize("camera", ["left", "strong"])
def test_plumb_bob_is_opencvs(rig_cameras, camera):
    calibration = calibrations(rig_cameras)[camera]
    lens = Lens(calibration)
    rng = np.random.default_rng(3)
    z = rng.uniform(0.1, 5.0, 500)
    x = rng.uniform(lens.safe[0], lens.safe[1], 500) * z
    y = rng.uniform(lens.safe[2], lens.safe[3], 500) * z
    points = np.column_stack([x, y, z])
    expected, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), lens.K, lens.dist)
    assert np.abs(lens.project(points) - expected.reshape(-1, 2)).max() < PROJECTION_TOLERANCE_PX


def test_view_volumes_contain_the_image_and_avoid_the_fold(rig_cameras):
    for calibration in (rig_cameras.left, STRONG):
        lens = Lens(calibration)
        xmin, xmax, ymin, ymax = lens.visible
        sxmin, sxmax, symin, symax = lens.safe
        assert sxmin <= xmin < 0 < xmax <= sxmax and symin <= ymin < 0 < ymax <= symax
        corner = max(np.hypot(x, y) for x in lens.safe[:2] for y in lens.safe[2:])
        assert corner < lens.fold
        # the corners of the image, undistorted, lie inside the visible volume
        w, h = calibration.width, calibration.height
        corners = lens.normalise(np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]]))
        assert xmin < corners[0, 0] and corners[1, 0] < xmax


def test_fold_radius():
    assert fold_radius(np.array([-0.08, 0.01, 0.0, 0.0, 0.0])) == np.inf  # always growing
    r = fold_radius(np.array([-0.25, 0.0, 0.0, 0.0, 0.0]))
    assert r == pytest.approx(np.sqrt(1.0 / 0.75))  # d/dr (r - 0.25 r^3) = 0
