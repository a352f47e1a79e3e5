"""The operator page and collision-aware motion, in a real Chromium against a real
`uw3hil sim`: a path the backend refuses as too close is drawn with its too-close stretch
red, named in plain words, and cannot be run; while jogging, the jog card shows the
nearest two solids and their distance, and nothing once the jog is released.

Where the bucket is comes from the site (the emulator's scene is the same site): the taps
are the OpenCV projections of a known object frame placed so that its goal lies past the
bucket's wall (as in tests/backend/api/test_collision.py). The distance shown while
jogging is judged against the collision model at the emulator's true joint angles.

The tests share one rig and one station and run in file order; each sets up what it needs.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from backend.collision.site import SiteClearance
from backend.config import BackendConfig
from backend.kinematics import ArmKinematics
from protocol.site import SiteConfig
from protocol.urdf import load_robot
from rig.scenes import DEFAULT_OBJECT

from .test_page import (
    MAGENTA_FRACTION,
    MIN_PATH_POINTS,
    SIDES,
    STILL_RAD,
    UI_TIMEOUT_S,
    assert_stays_still,
    canvas_patches,
    canvas_size,
    click,
    is_magenta,
    js,
    path_samples,
    press_jog_of_joint_1,
    pytestmark,  # noqa: F401  (the same marks and skip: a browser, processes)
    ready_to_move,
    state,
    tap_pose,
    truth_still,
    wait_until,
)

OFFSET_M = 0.150  # T_O of eq. 5 in protocol/rig.toml
GOAL_PAST_THE_WALL_M = (1.3, -0.75, -1.2)  # in the bucket's corner, past its -y wall
COLLISION_RGB = (0xFF, 0x20, 0x20)  # draw.js COLORS.collision
COLOUR_TOLERANCE = 12  # per channel: a stroke's inside is its colour exactly
RED_FRACTION = 0.9  # of the stretch's points with red around them (its dark dashes aside)
NOT_MAGENTA_FRACTION = 0.02  # of the stretch's points that may still show magenta
SPACING_PX = 2.0  # the stretch is short (some 50 px): checked densely along it
EDGE_PX = 3  # points this near the canvas's edge are not checked
BOUNDARY_PX = 12.0  # clear points this near the stretch may lie under its band
SHOWN_DISTANCE_MM = 5.0  # the readout against the model at the true posture (it moves)
NEAREST_TEXT = re.compile(r"^Nearest: (.+) – (.+) (\d+) mm$")


def object_past_the_wall() -> np.ndarray:
    """The default object's orientation, placed so that its goal (eq. 6) is there."""
    pose = DEFAULT_OBJECT.copy()
    pose[:3, 3] = np.array(GOAL_PAST_THE_WALL_M) + OFFSET_M * pose[:3, 0]
    return pose


def words(solid: str) -> str:
    return solid.replace("_", " ")


def is_collision_red(rgb: np.ndarray) -> np.ndarray:
    return (np.abs(rgb.astype(int) - COLLISION_RGB) <= COLOUR_TOLERANCE).all(axis=-1)


def on_canvas(page: Any, side: str, points: np.ndarray) -> np.ndarray:
    """The canvas pixels under ``points``, each once (the samples crowd where the motion
    slows, at the goal), off the canvas's edges."""
    width, height = canvas_size(page, side)
    pixels = np.unique(np.round(points).reshape(-1, 2), axis=0)
    inside = (pixels >= EDGE_PX).all(axis=1) & (pixels < (width - EDGE_PX, height - EDGE_PX)).all(
        axis=1
    )
    return pixels[inside]


def split_path(refused: dict, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Points along the refused path in a view, image px: (too close, clear). A segment is
    too close when both its samples' times lie in the stretch, clear when neither does;
    clear points near the stretch are left out (its thicker band may cover them)."""
    start, end = refused["stretch_s"]
    close = [start <= s["t_s"] <= end for s in refused["samples"]]
    path = refused["path"][side]
    assert len(path) == len(close), "one projected point per sample"
    red = path_samples([p if c else None for p, c in zip(path, close, strict=True)], SPACING_PX)
    clear = path_samples([None if c else p for p, c in zip(path, close, strict=True)], SPACING_PX)
    if len(red):
        gap = np.linalg.norm(clear[:, None] - red[None], axis=2).min(axis=1)
        clear = clear[gap > BOUNDARY_PX]
    return red, clear


def assert_drawn_red_where_too_close(page: Any, refused: dict) -> None:
    for side in SIDES:
        red, clear = (on_canvas(page, side, points) for points in split_path(refused, side))
        assert len(red) >= MIN_PATH_POINTS, f"only {len(red)} points of the stretch in {side}"
        assert len(clear) >= MIN_PATH_POINTS, f"only {len(clear)} clear points in {side}"
        stretch = canvas_patches(page, side, red.tolist(), half=2)
        reds = is_collision_red(stretch).any(axis=(1, 2))
        assert reds.mean() >= RED_FRACTION, (
            f"{side}: {reds.sum()} of {len(red)} points of the too-close stretch drawn red; "
            f"missing at {red[~reds][:5].round().tolist()} ..."
        )
        magenta = is_magenta(stretch[:, 2, 2]).mean()  # the patches' centres
        assert magenta <= NOT_MAGENTA_FRACTION, f"{side}: {magenta:.0%} of the stretch magenta"
        before = is_magenta(canvas_patches(page, side, clear.tolist(), half=1)).any(axis=(1, 2))
        assert before.mean() >= MAGENTA_FRACTION, (
            f"{side}: {before.sum()} of {len(clear)} clear points drawn magenta; "
            f"missing at {clear[~before][:5].round().tolist()} ..."
        )


def test_a_refused_path_is_drawn_red_where_too_close_named_and_not_run(
    operator_page, sim, cameras, save_screenshot
):
    page = operator_page
    ready_to_move(page, "assist")
    tap_pose(page, cameras, object_past_the_wall())
    wait_until(lambda: truth_still(sim), UI_TIMEOUT_S, "the arm at rest (truth)", page=page)
    q0 = np.array(sim.truth()["joints_rad"])
    js(page, "() => { window.uw3hil.refused = null; }")
    click(page, "#btn-plan")
    refused = wait_until(
        lambda: js(page, "() => window.uw3hil.refused"), UI_TIMEOUT_S, "the refusal", page=page
    )
    arm, other = refused["bodies"]
    assert other.startswith("bucket"), refused["bodies"]
    panel = page.locator("#plan-info")
    wait_until(
        lambda: panel.get_attribute("data-state") == "collision",
        UI_TIMEOUT_S,
        "the collision in the plan panel",
        page=page,
    )
    text = panel.inner_text()
    assert words(arm) in text and words(other) in text, text
    assert re.search(r"within \d+ mm of", text) and re.search(r"from \d+ % to \d+ %", text), text
    assert "move the target or approach from elsewhere" in text.lower(), text
    # Not a plan: nothing pending, nothing previewed, Go disabled and saying why.
    assert state(page)["pending_plan"] is False
    assert js(page, "() => window.uw3hil.preview") is None
    go = page.locator("#btn-go")
    assert go.is_disabled()
    assert "refused" in page.locator("#go-reason").inner_text()

    page.wait_for_timeout(300)  # the next animation frame draws the path
    assert_drawn_red_where_too_close(page, refused)
    save_screenshot(page, "collision-refused")

    moved = np.abs(np.array(sim.truth()["joints_rad"]) - q0).max()
    assert moved < STILL_RAD, f"the arm moved {moved:.2e} rad on a refused path"
    assert_stays_still(sim)
    assert go.is_disabled()

    # A new target clears the refused path: the panel waits for a preview again.
    tap_pose(page, cameras, DEFAULT_OBJECT)
    assert js(page, "() => window.uw3hil.refused") is None
    assert "Preview path" in page.locator("#plan-info").inner_text()


def nearest_model_mm(q: list[float]) -> float:
    """The nearest pair's distance (mm) at joint angles ``q`` by the backend's collision
    model, as the guard measures it (every counted pair within the slowdown distance)."""
    config = BackendConfig().collision
    site = SiteClearance(SiteConfig(), config, ArmKinematics.from_urdf())
    pairs = site.pairs_near(np.asarray(q, dtype=float))
    return min((p.distance_m * 1000 for p in pairs), default=math.inf)


def readout(page: Any) -> dict:
    """The jog card's clearance line (it takes the reason line's place while jogging)."""
    return js(
        page,
        """() => {
          const el = document.getElementById("clearance");
          return { shown: !el.hidden, text: el.textContent, title: el.title,
                   reason: !document.getElementById("jog-reason").hidden };
        }""",
    )


def test_jogging_shows_the_nearest_solids_and_release_clears_them(operator_page, sim):
    page = operator_page
    ready_to_move(page, "teleop")
    wait_until(
        lambda: (r := readout(page))["reason"] and not r["shown"],
        UI_TIMEOUT_S,
        "the reason line, no clearance, before the jog",
    )
    # Some solids are always within the guard's reach (at the boot posture the fingers are
    # about 40 mm from the wrist yaw link): a jog of joint 1 has a nearest pair throughout.
    press_jog_of_joint_1(page, sim)
    try:
        shown = wait_until(
            lambda: (r := readout(page))["shown"] and NEAREST_TEXT.match(r["text"]) and r,
            UI_TIMEOUT_S,
            "the nearest solids while jogging",
            page=page,
        )
        q = sim.truth()["joints_rad"]
    finally:
        page.mouse.up()
    assert not shown["reason"], "the reason line and the clearance share one place"
    arm, other, mm = NEAREST_TEXT.match(shown["text"]).groups()
    arm_solids = {words(solid.link) for solid in load_robot().collisions}
    assert arm in arm_solids and other != arm, shown
    model_mm = nearest_model_mm(q)
    assert abs(float(mm) - model_mm) < SHOWN_DISTANCE_MM, f"{shown}; the model {model_mm:.1f} mm"
    assert shown["title"].startswith(shown["text"] + "; "), shown  # and the guard's scale
    wait_until(lambda: state(page)["clearance"] is None, UI_TIMEOUT_S, "no clearance after release")
    wait_until(
        lambda: (r := readout(page))["reason"] and not r["shown"],
        UI_TIMEOUT_S,
        "the readout gone, the reason line back, after release",
        page=page,
    )


def test_the_readout_says_when_the_guard_slows_or_stops_the_jog(operator_page):
    """The words for a slowed and a stopped jog (the loop's guard itself is tested in
    tests/backend/control/test_collision_guard.py), from the page's own module."""
    slowed, barely, stopped, stopped_by_other, nothing_near, idle = js(
        operator_page,
        """async () => {
          const { clearanceLine } = await import(new URL("js/status.js", document.baseURI));
          const near = (scale, by) => ({ bodies: ["wrist_roll_link", "frame"],
            distance_mm: 20.4, scale, slowed_by: by });
          const pair = ["wrist_roll_link", "frame"];
          const other = ["jaw_left_finger", "frame"];
          return [near(0.4, pair), near(0.97, other), near(0, pair), near(0, other), null, null]
            .map((c, i) => clearanceLine(c, i < 5 ? "teleop" : "hold"));
        }""",
    )
    assert slowed["text"] == "Slowed ×0.4, 20 mm from frame" and slowed["level"] == "warn"
    assert slowed["title"] == (
        "Nearest: wrist roll link – frame 20 mm; slowed ×0.400 by wrist roll link – frame"
    )
    assert barely["text"] == "Nearest: wrist roll link – frame 20 mm", barely
    assert barely["title"].endswith("slowed ×0.970 by jaw left finger – frame"), barely
    assert stopped["text"] == "Stopped 20 mm from frame — back out" and stopped["level"] == "bad"
    assert stopped_by_other["text"] == "Stopped near frame — back out"
    assert nothing_near["text"] == "Nearest: nothing near"
    assert idle is None
