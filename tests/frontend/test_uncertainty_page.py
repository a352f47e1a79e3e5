"""The estimate's uncertainty on the page, in a real Chromium against a real `uw3hil sim`:
taps with X on the wrong side of T in one view are refused, the panel says why and which
taps to place again, and both X markers are ringed; an accepted target is drawn with its
95 % ellipse (the orange outline over the projected ellipsoid the backend sends) and a cone
on each axis (the canvas changes inside each cone's polygon when the cones are drawn).

The tests share the rig and the station of the page tests' module fixtures (conftest.py)
and run in file order.
"""

from __future__ import annotations

import base64
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from rig.processes import Rig, running_sim
from rig.scenes import ideal_taps
from rig.study import OBJECTS
from tests.backend.vision.rendered import distance_to_polyline, handle_lines

from .conftest import PAGE_TEST_SETTINGS, SCREENSHOT_DIR_ENV
from .test_page import (
    SIDES,
    TAP_PLACEMENT_PX,
    UI_TIMEOUT_S,
    canvas_patches,
    image_to_client,
    js,
    pytestmark,  # noqa: F401  (the same marks and skip: a browser, processes)
    set_snap,
    state,
    take_control,
    tap_pose,
    wait_until,
)

REDO_RGB = (0xFF, 0xB0, 0x20)  # draw.js COLORS.redo
COLOUR_TOLERANCE = 12
RING_RADIUS_CSS = 26  # draw.js: twice a marker's radius
DRAWN_FRACTION = 0.8  # of the sampled points that show what is drawn there
CONE_FRACTION = 0.6  # of a cone's points: markers, labels and other axes cover some of it
CHANGED_LEVEL = 12  # a channel changing more than this: something was drawn there
AXIS_CLEARANCE_PX = 4.0  # cone samples this far from the axis line (drawn over the cone)
MIN_CONE_SAMPLES = 20  # a cone narrower than this (a sliver along its axis) is not judged
# The second of the study's Table 1 points: its axes' bounds under the plain estimate are
# near 20 deg at 1.5 px, so the cones are wide enough to see and to sample (the refined
# estimate's, the backend's default, are a few degrees: slivers under the axis lines).
WIDE = OBJECTS["P2"]
# This module's rig estimates the plain way: what is tested is how the page draws the
# bounds it is sent and the refusals it is told of, whichever estimate they come from.
PLAIN_ESTIMATE = {**PAGE_TEST_SETTINGS, "UW3HIL_BACKEND__ESTIMATION__REFINE": "false"}


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory, tokens: dict) -> Iterator[Rig]:
    with running_sim(tmp_path_factory.mktemp("sim"), tokens, settings=PLAIN_ESTIMATE) as rig:
        yield rig


def is_colour(rgb: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    return (np.abs(rgb.astype(int) - colour) <= COLOUR_TOLERANCE).all(axis=-1)


def is_orange(rgb: np.ndarray) -> np.ndarray:
    """The ellipse's orange, smoothed at the edges of a thin stroke: red high, green half,
    blue low (T's yellow has more green, the x axis's red none)."""
    r, g, b = (rgb[..., k].astype(int) for k in range(3))
    return (r > 200) & (g > 120) & (g < 185) & (b < 90)


def image_px_per_css_px(page: Any, side: str) -> float:
    return js(
        page,
        "(s) => { const c = document.querySelector(s); "
        "return c.width / c.getBoundingClientRect().width; }",
        f"#view-{side}",
    )


def clear_taps(page: Any) -> None:
    if page.locator("#btn-clear-taps").is_enabled():
        page.locator("#btn-clear-taps").click()
    wait_until(
        lambda: js(page, "() => Object.values(window.uw3hil.taps).every((v) => !v.t)"),
        UI_TIMEOUT_S,
        "the taps cleared",
        page=page,
    )


def tap_pixels(page: Any, taps: dict) -> None:
    """Clears the taps and taps these pixels, T, X, Y on each view, with the mouse."""
    take_control(page)
    set_snap(page, False)
    clear_taps(page)
    for side in SIDES:
        for key in "txy":
            page.mouse.click(*image_to_client(page, side, taps[side][key]))


# -- snapping ------------------------------------------------------------------------------
SNAP_SIDE = "right"  # the arm at rest hides part of the handle from the left camera
INSIDE_PX = 2.0  # the press, this far inside the handle from its silhouette line
SNAP_TOL_PX = 1.5  # the snapped point to the silhouette line (OpenCV's projection)
SNAP_RING_CSS = 6  # draw.js snapSuggestion's ring radius
WHITE_LEVEL = 225


def press_inside_the_handle(page: Any) -> tuple[np.ndarray, np.ndarray]:
    """Mouse down 2 px inside the handle from its first silhouette line, in the middle of
    the bar: the line (projected by OpenCV from the scene's geometry) and the press (px)."""
    axis, line, _ = handle_lines(SNAP_SIDE)
    i = len(line) // 2
    inward = (axis[i] - line[i]) / np.linalg.norm(axis[i] - line[i])
    press = line[i] + INSIDE_PX * inward
    page.mouse.move(*image_to_client(page, SNAP_SIDE, tuple(press)))
    page.mouse.down()
    return line, press


def test_a_tap_snaps_to_the_handle_s_edge_shown_first_and_the_operator_can_refuse_it(
    operator_page, save_screenshot
):
    page = operator_page
    take_control(page)
    set_snap(page, True)
    clear_taps(page)
    line, press = press_inside_the_handle(page)
    suggestion = wait_until(
        lambda: js(page, "() => window.uw3hil.snap"), UI_TIMEOUT_S, "a snap suggestion", page
    )
    snapped = np.array(suggestion["snapped"])
    assert suggestion["camera"] == SNAP_SIDE and suggestion["kind"] == "edge", suggestion
    assert distance_to_polyline(snapped, line) < SNAP_TOL_PX, (snapped, press)
    assert "on the edge (ring)" in page.locator("#tap-step").inner_text()
    # Shown before it is taken: the white ring around the snapped point on the view.
    page.wait_for_timeout(300)
    radius = SNAP_RING_CSS * image_px_per_css_px(page, SNAP_SIDE)
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = snapped + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    patches = canvas_patches(page, SNAP_SIDE, ring.tolist(), half=1)
    white = (patches >= WHITE_LEVEL).all(axis=-1).any(axis=(1, 2)).mean()
    assert white >= DRAWN_FRACTION, f"the snap ring at only {white:.0%} of its points"
    assert js(page, f"() => window.uw3hil.taps.{SNAP_SIDE}.t") is None  # not placed yet
    save_screenshot(page, "snap-suggestion")  # the loupe shows the ring too

    page.mouse.up()
    placed = js(page, f"() => window.uw3hil.taps.{SNAP_SIDE}.t")
    assert placed == pytest.approx(snapped.tolist(), abs=1e-9)
    assert page.locator("#btn-unsnap").is_visible()
    assert "T snapped" in page.locator("#tap-step").inner_text()

    # Refused afterwards: Keep my tap puts T back where the mouse was released.
    page.locator("#btn-unsnap").click()
    raw = js(page, f"() => window.uw3hil.taps.{SNAP_SIDE}.t")
    assert np.abs(np.subtract(raw, press)).max() < TAP_PLACEMENT_PX, (raw, press)
    assert distance_to_polyline(raw, line) > INSIDE_PX - TAP_PLACEMENT_PX
    assert page.locator("#btn-unsnap").is_hidden()

    # Refused before: with snapping off nothing is suggested and the tap is the press.
    set_snap(page, False)
    clear_taps(page)
    press_inside_the_handle(page)
    page.wait_for_timeout(500)
    assert js(page, "() => window.uw3hil.snap") is None
    page.mouse.up()
    raw = js(page, f"() => window.uw3hil.taps.{SNAP_SIDE}.t")
    assert np.abs(np.subtract(raw, press)).max() < TAP_PLACEMENT_PX, (raw, press)
    clear_taps(page)


def test_an_x_flipped_in_one_view_is_refused_and_both_x_are_ringed(operator_page, cameras):
    page = operator_page
    taps = ideal_taps(cameras, WIDE)
    t, x = np.array(taps["left"]["t"]), np.array(taps["left"]["x"])
    taps["left"]["x"] = tuple(2 * t - x)  # X on the other side of T in the left view
    tap_pixels(page, taps)
    panel = page.locator("#estimate-info")
    wait_until(
        lambda: panel.get_attribute("data-state") == "refused", UI_TIMEOUT_S, "the refusal", page
    )
    text = panel.inner_text()
    assert "disagree on the direction of the approach axis" in text, text
    assert "tap X again in that view" in text, text
    redo = page.locator("#estimate-redo").inner_text()
    assert redo.startswith("Place again: X in the") and "or X in the" in redo, redo
    assert sorted((r["camera"], r["tap"]) for r in js(page, "() => window.uw3hil.redo")) == [
        ("left", "x"),
        ("right", "x"),
    ]
    assert state(page)["has_target"] is False
    page.wait_for_timeout(300)  # the next animation frame draws the rings
    for side in SIDES:
        radius = RING_RADIUS_CSS * image_px_per_css_px(page, side)
        angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        ring = np.array(taps[side]["x"]) + radius * np.column_stack(
            [np.cos(angles), np.sin(angles)]
        )
        patches = canvas_patches(page, side, ring.tolist(), half=2)
        drawn = is_colour(patches, REDO_RGB).any(axis=(1, 2)).mean()
        # The ring is dashed (5 on, 4 off): some of its points fall in the gaps.
        assert drawn >= 0.4, f"{side}: the redo ring at only {drawn:.0%} of its points"


DETAIL_HALF_PX = (90, 60)  # the crop around T*, image px
DETAIL_ZOOM = 4


def save_detail(page: Any, target: dict, path: Path) -> None:
    """Both views' canvases around T*, enlarged (nearest pixel): what the page drew there,
    for the docs (to ``path`` and, like the screenshots, to $UW3HIL_SCREENSHOT_DIR)."""
    images = []
    for side in SIDES:
        data = js(page, "(s) => document.querySelector(s).toDataURL('image/png')", f"#view-{side}")
        png = np.frombuffer(base64.b64decode(data.split(",", 1)[1]), np.uint8)
        image = cv2.imdecode(png, cv2.IMREAD_COLOR)
        u, v = np.round(target["overlay"][side]["object"]["origin"]).astype(int)
        (hu, hv), (height, width) = DETAIL_HALF_PX, image.shape[:2]
        u, v = min(max(u, hu), width - hu), min(max(v, hv), height - hv)
        crop = image[v - hv : v + hv, u - hu : u + hu]
        images.append(cv2.resize(crop, None, fx=DETAIL_ZOOM, fy=DETAIL_ZOOM, interpolation=0))
    detail = np.hstack([images[0], np.zeros((images[0].shape[0], 8, 3), np.uint8), images[1]])
    cv2.imwrite(str(path), detail)
    if target_dir := os.environ.get(SCREENSHOT_DIR_ENV):
        shutil.copyfile(path, Path(target_dir) / path.name)


def polygon_samples(polygon: np.ndarray, origin: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """Points inside a convex polygon, clear of the axis segment origin-tip, image px."""
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    grid = np.stack(np.meshgrid(*(np.arange(a, b) for a, b in zip(lo, hi, strict=True))), -1)
    points = grid.reshape(-1, 2).astype(float)
    edges = np.roll(polygon, -1, axis=0) - polygon
    cross = edges[:, 0] * (points[:, None, 1] - polygon[:, 1]) - edges[:, 1] * (
        points[:, None, 0] - polygon[:, 0]
    )
    inside = (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)
    along = np.clip((points - origin) @ (tip - origin) / np.sum((tip - origin) ** 2), 0, 1)
    gap = np.linalg.norm(points - (origin + along[:, None] * (tip - origin)), axis=1)
    return points[inside & (gap > AXIS_CLEARANCE_PX)]


def test_the_ellipse_and_the_cones_are_drawn(operator_page, cameras, save_screenshot):
    page = operator_page
    target = tap_pose(page, cameras, WIDE)
    assert target["uncertainty"] is not None
    # No new video frames from here: what changes on the canvas is the overlay alone.
    js(page, "() => window.uw3hil.ws.send(JSON.stringify({type: 'video', enabled: false}))")
    page.wait_for_timeout(500)
    shot = save_screenshot(page, "estimate-uncertainty")
    save_detail(page, target, shot.with_name("estimate-uncertainty-detail.png"))
    for side in SIDES:
        overlay = target["overlay"][side]
        ellipse = np.array(overlay["ellipse"])
        orange = is_orange(canvas_patches(page, side, ellipse.tolist(), half=2))
        assert orange.any(axis=(1, 2)).mean() >= DRAWN_FRACTION, f"{side}: no ellipse"
        frame = overlay["object"]
        samples = {
            axis: polygon_samples(
                np.array(overlay["cones"][axis]), np.array(frame["origin"]), np.array(frame[axis])
            )
            for axis in "xyz"
        }
        with_cones = {
            a: canvas_patches(page, side, p.tolist())
            for a, p in samples.items()
            if len(p) >= MIN_CONE_SAMPLES
        }
        js(
            page,
            "(s) => { window.uw3hil.target.overlay[s].cones = null; window.uw3hil.redraw(); }",
            side,
        )
        page.wait_for_timeout(300)
        for axis, before in with_cones.items():
            after = canvas_patches(page, side, samples[axis].tolist())
            changed = (np.abs(before.astype(int) - after.astype(int)) > CHANGED_LEVEL).any(axis=-1)
            assert changed.mean() >= CONE_FRACTION, f"{side} {axis}: cone at {changed.mean():.0%}"
        assert with_cones, f"{side}: no cone wide enough to sample"
    js(page, "() => window.uw3hil.ws.send(JSON.stringify({type: 'video', enabled: true}))")
