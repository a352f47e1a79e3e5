"""The operator page in a real Chromium against a real `uw3hil sim` (bus server, emulator,
backend as separate processes): video, taps to a target, the preview, Go, Stop and
E-stop from another station, and jogging, judged by the emulator's simulation truth and
by OpenCV's projection of the true object frames (independent of the backend and page).

The tests share one rig and one operator station and run in file order; each sets up
what it needs (control, enable, mode, a target) itself, so any one also runs alone.
"""

from __future__ import annotations

import itertools
import math
import re
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.kinematics import ArmKinematics
from emulator.world.tasks import handle_grasp_pose
from protocol import timing
from rig.browser import chromium_executable
from rig.scenes import DEFAULT_OBJECT, ideal_taps

pytestmark = [
    pytest.mark.browser,
    pytest.mark.processes,
    pytest.mark.skipif(
        chromium_executable() is None,
        reason="no Chromium: /usr/bin/chromium or `chromium` on PATH is needed for the page "
        "tests (`./uw3hil test` installs Debian's chromium when run as root with apt-get)",
    ),
]

SIDES = ("left", "right")
OPERATOR = "op"

ESTIMATE_POSITION_TOLERANCE_MM = 10.0
ESTIMATE_ROTATION_TOLERANCE_DEG = 2.0
GOAL_POSITION_TOLERANCE_MM = 3.0  # the backend's goal tolerance (2 mm) plus a margin
GOAL_ROTATION_TOLERANCE_DEG = 1.0
TAP_PLACEMENT_PX = 0.05  # image px: a marker lands where the pointer was (float rounding)
FRAMES_SEEN = 10  # new frames per view that count as "playing"
NOT_BLACK_LEVEL = 40  # some sampled pixel has a channel above this (0..255)
MAGENTA_FRACTION = 0.9  # of the path's sample points clear of other overlays
PATH_SPACING_PX = 4.0  # the path is checked this often along its length (image px)
CLUTTER_RADIUS_PX = 70.0  # frames, their labels and the markers around the object
MAGENTA_BACKGROUND_FRACTION = 0.1  # a view that is magenta all over proves nothing
MIN_PATH_POINTS = 10  # path samples to check in each view, or the check proves little
MOVING_RAD_S = 0.005  # a joint faster than this (truth) is moving
STILL_RAD_S = 1e-4  # every joint slower than this (truth) is at rest
STILL_RAD = 2e-4  # a joint at rest moves less than this over the rest window
REST_WINDOW_S = 1.0
JOG_MOVED_RAD = 0.02  # joint 1 has visibly moved under the held button
JOG_OTHERS_RAD = 2e-3  # the joints not jogged stay put
UI_TIMEOUT_S = 45.0  # a page on two shared cores can take many seconds to answer
ENABLE_RETRY_MS = 3000  # the backend's own enable gives up after 3 s
MOTION_TIMEOUT_S = 120.0  # the longest motion here is ~12 s planned; generous for load
ESTIMATE_TEXT = re.compile(
    r"x\s+(-?\d+(?:\.\d+)?)\s+y\s+(-?\d+(?:\.\d+)?)\s+z\s+(-?\d+(?:\.\d+)?)\s*mm"
)
MINUS = "\u2212"  # the page writes a real minus sign
# A second reachable object 0.3 m to the right of the default one: a 3.8-s motion from
# the default object's goal (planned and checked against the rig's arm).
OTHER_OBJECT = DEFAULT_OBJECT.copy()
OTHER_OBJECT[:3, 3] += (0.0, -0.3, 0.0)


# -- waiting and reading -----------------------------------------------------------------------
def wait_until(predicate: Callable[[], Any], timeout: float, what: str, page: Any = None) -> Any:
    """The first truthy value of ``predicate``; fails the test after ``timeout`` s, saying
    what the station showed then when ``page`` is given."""
    if value := timing.wait_until(predicate, timeout, poll_s=0.05):
        return value
    shown = ""
    if page is not None:
        s = state(page)
        shown = (
            f"; the page shows activity {s['activity']!r}, fault {s['fault']!r}, "
            f"message {page.locator('#message').inner_text()!r}"
        )
    pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}{shown}")


def js(page: Any, expression: str, arg: Any = None) -> Any:
    return page.evaluate(expression, arg)


def state(page: Any) -> dict:
    return js(page, "() => window.uw3hil.state")


def truth_still(sim: Any) -> bool:
    return max(abs(v) for v in sim.truth()["joint_speeds_rad_s"]) < STILL_RAD_S


def truth_moving(sim: Any) -> bool:
    return max(abs(v) for v in sim.truth()["joint_speeds_rad_s"]) > MOVING_RAD_S


def assert_stays_still(sim: Any) -> None:
    rest = np.array(sim.truth()["joints_rad"])
    deadline = time.monotonic() + REST_WINDOW_S
    while time.monotonic() < deadline:
        drift = np.abs(np.array(sim.truth()["joints_rad"]) - rest).max()
        assert drift < STILL_RAD, f"the arm moved {drift:.2e} rad after coming to rest"
        time.sleep(0.1)


def image_to_client(page: Any, side: str, uv: tuple[float, float]) -> tuple[float, float]:
    xy = js(page, "([c, u, v]) => window.uw3hil.imageToClient(c, u, v)", [side, *uv])
    return xy["x"], xy["y"]


def canvas_patches(page: Any, side: str, points: list, half: int = 0) -> np.ndarray:
    """RGB patches (2 half + 1 px square) of a view's canvas around image points: the
    drawing buffer is the camera's resolution, so image px (u, v) is canvas px round(u, v)."""
    flat = js(
        page,
        """([id, points, half]) => {
          const ctx = document.querySelector(id).getContext("2d");
          return points.map(([u, v]) => Array.from(ctx.getImageData(
            Math.round(u) - half, Math.round(v) - half, 2 * half + 1, 2 * half + 1).data));
        }""",
        [f"#view-{side}", [list(p) for p in points], half],
    )
    size = 2 * half + 1
    return np.array(flat, dtype=np.uint8).reshape(len(points), size, size, 4)[..., :3]


def canvas_grid(page: Any, side: str, count: int = 20) -> np.ndarray:
    """A count x count grid of single canvas pixels over the whole view, RGB."""
    width, height = canvas_size(page, side)
    points = [
        (u, v) for u in np.linspace(2, width - 3, count) for v in np.linspace(2, height - 3, count)
    ]
    return canvas_patches(page, side, points)


def is_magenta(rgb: np.ndarray) -> np.ndarray:
    r, g, b = (rgb[..., k].astype(int) for k in range(3))
    return (r > 170) & (b > 170) & (g < 110)


def frame_error(position_m: Any, rotation: np.ndarray, pose: np.ndarray) -> tuple[float, float]:
    """(mm, deg) between a frame and the 4x4 ``pose`` (scipy's rotation magnitude)."""
    mm = float(np.linalg.norm(np.asarray(position_m) - pose[:3, 3])) * 1000
    deg = math.degrees(Rotation.from_matrix(rotation.T @ pose[:3, :3]).magnitude())
    return mm, deg


# -- the station's controls --------------------------------------------------------------------
def click(page: Any, selector: str) -> None:
    button = page.locator(selector)
    if not timing.wait_until(button.is_enabled, UI_TIMEOUT_S, poll_s=0.05):
        pytest.fail(
            f"{selector} stayed disabled for {UI_TIMEOUT_S:.0f} s: "
            f"{button.get_attribute('title')!r}; fault {state(page)['fault']!r}"
        )
    button.click()


def take_control(page: Any) -> None:
    if (state(page)["control"] or {}).get("holder") != OPERATOR:
        click(page, "#btn-control")
    wait_until(
        lambda: state(page)["control"]["holder"] == OPERATOR, UI_TIMEOUT_S, "control to be ours"
    )


def enabled(page: Any) -> bool:
    s = state(page)
    return s["controller"]["state"] == "ENABLED" and not s["fault"]


def enable(page: Any) -> None:
    """Enable / reset until the controller is enabled without a fault, pressing again
    while one remains (as an operator would after a fault on a starved machine)."""
    deadline = time.monotonic() + UI_TIMEOUT_S * 2
    while not enabled(page):
        if time.monotonic() > deadline:
            pytest.fail(f"not enabled: {state(page)['controller']} fault {state(page)['fault']!r}")
        if page.locator("#btn-enable").is_enabled():
            page.locator("#btn-enable").click()
        page.wait_for_timeout(ENABLE_RETRY_MS)


def set_mode(page: Any, mode: str) -> None:
    if state(page)["mode"] != mode:
        click(page, f"#mode-{mode}")
    wait_until(lambda: state(page)["mode"] == mode, UI_TIMEOUT_S, f"mode {mode}")


def ready_to_move(page: Any, mode: str) -> None:
    take_control(page)
    enable(page)
    set_mode(page, mode)


# -- tapping -------------------------------------------------------------------------------------
def canvas_size(page: Any, side: str) -> tuple[int, int]:
    """The view's image size, px (its canvas's drawing buffer)."""
    return tuple(
        js(
            page,
            "(s) => [document.querySelector(s).width, document.querySelector(s).height]",
            f"#view-{side}",
        )
    )


def set_snap(page: Any, on: bool) -> None:
    """Snapping on or off (the page's toggle). The taps of exact projections turn it off:
    a tap is only snapped when the suggestion comes before the release, which a click may
    or may not leave time for."""
    button = page.locator("#btn-snap")
    if (button.get_attribute("aria-pressed") == "true") != on:
        button.click()
    assert button.get_attribute("aria-pressed") == str(on).lower()


def tap_pose(page: Any, cameras: Any, pose: np.ndarray) -> dict:
    """Takes control (the target is the holder's to set), clears the taps, taps the
    projections (OpenCV) of ``pose``'s T, X and Y on both views in that order with real
    mouse clicks, checks that every marker landed exactly where it was tapped and returns
    the page's target."""
    take_control(page)
    set_snap(page, False)
    expected = ideal_taps(cameras, pose)
    if page.locator("#btn-clear-taps").is_enabled():  # disabled with nothing to clear
        page.locator("#btn-clear-taps").click()
    wait_until(
        lambda: (
            js(page, "() => Object.values(window.uw3hil.taps).every((v) => !v.t && !v.x && !v.y)")
            and state(page)["has_target"] is False
        ),
        UI_TIMEOUT_S,
        "the taps and the backend's target to be cleared",
        page=page,
    )
    for side in SIDES:
        for key in "txy":
            page.mouse.click(*image_to_client(page, side, expected[side][key]))
    placed = js(page, "() => window.uw3hil.taps")
    for side in SIDES:
        for key in "txy":
            assert placed[side][key] is not None, f"{side} {key.upper()} was not placed"
            offset = np.subtract(placed[side][key], expected[side][key])
            assert np.abs(offset).max() < TAP_PLACEMENT_PX, (
                f"{side} {key.upper()} landed {offset} px from where it was tapped"
            )
    return wait_until(
        lambda: state(page)["has_target"] and target_for(page, expected),
        UI_TIMEOUT_S,
        "the page's estimate, the backend's current target",
        page=page,
    )


def target_for(page: Any, taps: dict) -> dict | None:
    """The page's target once it is the one estimated from ``taps`` (its object origin
    projects onto both T taps)."""
    target = js(page, "() => window.uw3hil.target")
    if not target:
        return None
    for side in SIDES:
        origin = target["overlay"][side]["object"]["origin"]
        if origin is None or math.dist(origin, taps[side]["t"]) > 2.0:
            return None
    return target


def plan(page: Any, cameras: Any, pose: np.ndarray) -> dict:
    """Assist mode, a target at ``pose`` and the page's preview of the pending plan."""
    ready_to_move(page, "assist")
    tap_pose(page, cameras, pose)
    js(page, "() => { window.uw3hil.preview = null; }")
    click(page, "#btn-plan")
    return wait_until(
        lambda: state(page)["pending_plan"] and js(page, "() => window.uw3hil.preview"),
        UI_TIMEOUT_S,
        "the preview of the pending plan",
        page=page,
    )


# -- the tests -------------------------------------------------------------------------------------
def test_both_videos_play(operator_page):
    page = operator_page
    before = js(page, "() => ({...window.uw3hil.stats.frames})")
    wait_until(
        lambda: all(
            js(page, "() => window.uw3hil.stats.frames")[s] >= before[s] + FRAMES_SEEN
            for s in SIDES
        ),
        UI_TIMEOUT_S * 2,
        f"{FRAMES_SEEN} new frames drawn on each view",
    )
    for side in SIDES:
        samples = canvas_grid(page, side)
        assert samples.max() > NOT_BLACK_LEVEL, f"the {side} view is black"
        assert samples.std() > 1.0, f"the {side} view is one flat colour"


def view_marks(page: Any) -> dict[str, tuple[str | None, str]]:
    """Per view: its figure's data-stale and its frame age label."""
    return js(
        page,
        """() => Object.fromEntries(['left', 'right'].map((side) => [side, [
            document.querySelector(`figure.view[data-camera=${side}]`).dataset.stale ?? null,
            document.getElementById(`age-${side}`).textContent]]))""",
    )


def test_frames_older_than_the_limit_are_not_drawn_and_the_views_say_stale(operator_page):
    """The backend's age limit reaches the page in hello; with it cut to a microsecond
    every frame that arrives is too old: none is drawn, each is counted as dropped, and
    both views are marked stale. With the limit back, frames are drawn again."""
    page = operator_page
    limit = js(page, "() => window.uw3hil.hello.limits.video_max_frame_age_s")
    assert limit == 0.5  # [backend.streams] max_frame_age_s, the default
    hops = js(page, "() => window.uw3hil.stats.video.hops_ms")
    for hop in ("capture_to_served", "served_to_received", "received_to_relayed"):
        assert hops[hop], f"no {hop} times: the page did not get header version 2"
    assert all(value > -2.0 for values in hops.values() for value in values), hops  # 1 ms clock
    drawn = js(
        page,
        """() => { window.uw3hil.hello.limits.video_max_frame_age_s = 1e-6;
                   return {...window.uw3hil.stats.frames}; }""",
    )
    try:
        dropped = js(page, "() => ({...window.uw3hil.stats.video.stale})")
        wait_until(
            lambda: (
                sum(js(page, "() => window.uw3hil.stats.video.stale").values())
                >= sum(dropped.values()) + FRAMES_SEEN
            ),
            UI_TIMEOUT_S,
            f"{FRAMES_SEEN} frames dropped as too old",
        )
        marks = wait_until(
            lambda: (
                (m := view_marks(page))
                and all(stale == "true" and text.startswith("STALE") for stale, text in m.values())
                and m
            ),
            UI_TIMEOUT_S,
            "both views marked stale",
        )
        assert js(page, "() => window.uw3hil.stats.frames") == drawn, "a too old frame was drawn"
    finally:
        js(page, f"() => {{ window.uw3hil.hello.limits.video_max_frame_age_s = {limit}; }}")
    assert all("frame age" in text for _, text in marks.values()), marks
    wait_until(
        lambda: all(js(page, "() => window.uw3hil.stats.frames")[s] >= drawn[s] + 3 for s in SIDES),
        UI_TIMEOUT_S,
        "frames drawn again",
    )
    wait_until(
        lambda: all(stale == "false" for stale, _ in view_marks(page).values()),
        UI_TIMEOUT_S,
        "both views fresh again",
    )


def test_tapping_the_tool_handle_estimates_its_grasp_frame(operator_page, sim, cameras, scene):
    page = operator_page
    tool_pose = np.array(sim.truth()["world"]["tool"]["pose"])
    grasp = handle_grasp_pose(scene, tool_pose)
    target = tap_pose(page, cameras, grasp)
    mm, deg = frame_error(target["position_m"], np.array(target["rotation"]), grasp)
    assert mm < ESTIMATE_POSITION_TOLERANCE_MM, f"estimate {mm:.1f} mm from the handle"
    assert deg < ESTIMATE_ROTATION_TOLERANCE_DEG, f"estimate {deg:.2f} deg off the handle"
    text = page.locator("#estimate-info").inner_text()
    assert_estimate_text(text, grasp)


def assert_estimate_text(text: str, pose: np.ndarray) -> None:
    """The position the operator reads ("x 1185  y −550  z −1026 mm") is the true one."""
    found = ESTIMATE_TEXT.search(text.replace(MINUS, "-"))
    assert found, f"no position in #estimate-info: {text!r}"
    shown_mm = np.array([float(v) for v in found.groups()])
    error = np.linalg.norm(shown_mm - pose[:3, 3] * 1000)
    assert error < ESTIMATE_POSITION_TOLERANCE_MM, f"#estimate-info is {error:.1f} mm off: {text!r}"


def path_samples(path: list, spacing_px: float) -> np.ndarray:
    """Points every ``spacing_px`` along a polyline (gaps, None, break it), image px."""
    out = []
    for a, b in itertools.pairwise(path):
        if a is None or b is None:
            continue
        a, b = np.asarray(a, float), np.asarray(b, float)
        steps = max(1, int(np.linalg.norm(b - a) // spacing_px))
        out += [a + (b - a) * k / steps for k in range(steps)]
    return np.array(out).reshape(-1, 2)


def clutter(page: Any, side: str) -> np.ndarray:
    """Where other overlays lie over the path: the object's and the goal's frames (origin,
    axis tips, labels) and the tap markers, image px."""
    overlay = js(page, "() => window.uw3hil.target.overlay")[side]
    points = [p for frame in ("object", "goal") for p in overlay[frame].values() if p]
    points += [p for p in js(page, "() => window.uw3hil.taps")[side].values() if p]
    return np.array(points, float).reshape(-1, 2)


def test_the_preview_is_drawn_in_magenta(operator_page, cameras):
    page = operator_page
    preview = plan(page, cameras, DEFAULT_OBJECT)
    page.wait_for_timeout(300)  # the next animation frame draws the path
    assert_preview_drawn(page, preview)


def assert_preview_drawn(page: Any, preview: dict) -> None:
    """The previewed path is magenta on both views' canvases, and little else is."""
    for side in SIDES:
        width, height = canvas_size(page, side)
        samples = path_samples(preview["path"][side], PATH_SPACING_PX)
        inside = (samples >= 3).all(axis=1) & (samples < (width - 3, height - 3)).all(axis=1)
        busy = clutter(page, side)
        distance = np.linalg.norm(samples[:, None] - busy[None], axis=2).min(axis=1)
        clear = samples[inside & (distance > CLUTTER_RADIUS_PX)]
        assert len(clear) >= MIN_PATH_POINTS, f"only {len(clear)} path points clear in {side}"
        patches = canvas_patches(page, side, clear.tolist(), half=2)
        hits = is_magenta(patches).any(axis=(1, 2))
        assert hits.mean() >= MAGENTA_FRACTION, (
            f"{side}: {hits.sum()} of {len(clear)} path points drawn magenta; "
            f"missing at {clear[~hits][:5].round().tolist()} ..."
        )
        background = is_magenta(canvas_grid(page, side)).mean()
        assert background < MAGENTA_BACKGROUND_FRACTION, f"{side} is {background:.0%} magenta"


def test_go_moves_the_arm_to_the_goal(operator_page, sim, cameras, save_screenshot):
    page = operator_page
    ready_to_move(page, "assist")  # a fault since the preview (a starved machine) drops it
    if not (state(page)["pending_plan"] and js(page, "() => window.uw3hil.preview")):
        plan(page, cameras, DEFAULT_OBJECT)
    goal = js(page, "() => window.uw3hil.target.goal")
    save_screenshot(page, "page-before-go")
    click(page, "#btn-go")
    wait_until(
        lambda: state(page)["activity"] == "assist", UI_TIMEOUT_S, "the motion to start", page=page
    )
    wait_until(
        lambda: (s := state(page))["activity"] == "hold" and s["last_result"],
        MOTION_TIMEOUT_S,
        "the motion to end",
        page=page,
    )
    s = state(page)
    assert s["fault"] is None, s["fault"]
    assert s["last_result"]["reached"], s["last_result"]
    goal_pose = np.eye(4)
    goal_pose[:3, :3] = Rotation.from_quat(goal["quaternion_xyzw"]).as_matrix()
    goal_pose[:3, 3] = goal["position_m"]
    tcp = ArmKinematics.from_urdf().fk(sim.truth()["joints_rad"])
    mm, deg = frame_error(tcp[:3, 3], tcp[:3, :3], goal_pose)
    assert mm < GOAL_POSITION_TOLERANCE_MM, f"the true TCP ended {mm:.1f} mm from the goal"
    assert deg < GOAL_ROTATION_TOLERANCE_DEG, f"the true TCP ended {deg:.2f} deg off the goal"
    save_screenshot(page, "page-after-go")


def start_motion(page: Any, sim: Any, cameras: Any, pose: np.ndarray) -> None:
    plan(page, cameras, pose)
    click(page, "#btn-go")
    wait_until(
        lambda: (state(page)["motion"] or {}).get("progress", 0) > 0.2 and truth_moving(sim),
        MOTION_TIMEOUT_S,
        "the arm to be moving",
        page=page,
    )


def test_stop_and_estop_from_other_stations(operator_page, second_station, sim, cameras):
    page = operator_page
    viewer = second_station("watch")
    start_motion(page, sim, cameras, OTHER_OBJECT)
    click(viewer, "#btn-stop")
    wait_until(lambda: truth_still(sim), UI_TIMEOUT_S, "the arm to stop (truth)", page=page)
    assert state(viewer)["activity"] == "hold"
    assert_stays_still(sim)
    assert state(page)["activity"] == "hold", "a motion resumed after the stop"

    co_operator = second_station("co")
    start_motion(page, sim, cameras, DEFAULT_OBJECT)
    assert state(co_operator)["control"]["holder"] == OPERATOR
    click(co_operator, "#btn-estop")
    wait_until(
        lambda: sim.truth()["controller_state"] == "ESTOP", UI_TIMEOUT_S, "ESTOP in the emulator"
    )
    wait_until(
        lambda: truth_still(sim), UI_TIMEOUT_S, "the arm to stop after the e-stop", page=page
    )
    # The page learns of the e-stop a moment after the emulator: until it shows it, an
    # Enable / reset would look needless (the page would still say enabled).
    wait_until(lambda: not enabled(page), UI_TIMEOUT_S, "the page to show the e-stop", page=page)

    enable(page)
    wait_until(
        lambda: sim.truth()["controller_state"] == "ENABLED",
        UI_TIMEOUT_S,
        "the emulator to be enabled again",
    )
    wait_until(lambda: state(page)["fault"] is None, UI_TIMEOUT_S, "the fault to clear")


def press_jog_of_joint_1(page: Any, sim: Any) -> tuple[int, np.ndarray]:
    """Press (and hold: the caller releases) joint 1's jog button toward the middle of its
    range; the direction (+1 or -1) and the true joint angles before."""
    q0 = np.array(sim.truth()["joints_rad"])
    joint = state(page)["joints"][0]
    direction = 1 if q0[0] < (joint["soft_lower_rad"] + joint["soft_upper_rad"]) / 2 else -1
    box = page.locator(f'button.jog[data-joint="1"][data-dir="{direction:+d}"]').bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    return direction, q0


def test_a_jog_button_moves_its_joint_only_while_held(operator_page, sim):
    page = operator_page
    ready_to_move(page, "teleop")
    direction, q0 = press_jog_of_joint_1(page, sim)
    try:
        wait_until(
            lambda: direction * (sim.truth()["joints_rad"][0] - q0[0]) > JOG_MOVED_RAD,
            UI_TIMEOUT_S,
            "joint 1 to move while the button is held",
            page=page,
        )
        q1 = np.array(sim.truth()["joints_rad"])
        wait_until(
            lambda: direction * (sim.truth()["joints_rad"][0] - q1[0]) > JOG_MOVED_RAD,
            UI_TIMEOUT_S,
            "joint 1 to keep moving while the button is still held",
            page=page,
        )
        others = np.abs(np.array(sim.truth()["joints_rad"][1:]) - q0[1:]).max()
        assert others < JOG_OTHERS_RAD, f"other joints moved {others:.4f} rad"
    finally:
        page.mouse.up()
    wait_until(
        lambda: truth_still(sim), UI_TIMEOUT_S, "joint 1 to come to rest after release", page=page
    )
    assert_stays_still(sim)
