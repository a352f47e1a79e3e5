"""The page on the screens operators use, in one touch-enabled Chromium context resized
through them: a console (1920x1080), landscape tablets (1280x800, 1024x768) and a portrait
tablet (800x1280). In each: nothing scrolls sideways, STOP and E-STOP are on the screen
at the same place and hit-testable, every status value is shown whole, the camera views
are large, every visible control is a finger wide, and tapping the projected truth on
both views still gives the true target.

Run with ``UW3HIL_SCREENSHOT_DIR=docs/images`` to refresh the screenshots of the layouts.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from emulator.world.tasks import handle_grasp_pose
from rig.browser import PAGE_READY_TIMEOUT_S, open_page
from rig.scenes import DEFAULT_OBJECT, ideal_taps

from .test_page import (
    ESTIMATE_POSITION_TOLERANCE_MM,
    ESTIMATE_ROTATION_TOLERANCE_DEG,
    SIDES,
    UI_TIMEOUT_S,
    assert_estimate_text,
    assert_preview_drawn,
    click,
    frame_error,
    image_to_client,
    js,
    pytestmark,  # noqa: F401 (the same marks and skip)
    ready_to_move,
    state,
    take_control,
    tap_pose,
    wait_until,
)

LAYOUTS = [(1920, 1080), (1280, 800), (1024, 768), (800, 1280)]
# 15 mm at 160 dpi, the density of the coarsest panels in use: 94.5 CSS px at 1 px a dot.
STOP_MIN_HEIGHT_PX = 94.5
TOUCH_TARGET_PX = 48  # about 9 mm
VIEW_SHARE_PORTRAIT = 0.45  # of the viewport's width, each camera view
VIEW_SHARE_LANDSCAPE = 0.30
SAME_PLACE_PX = 1.0  # STOP and E-STOP from the screen's bottom-left corner, across layouts
FIT_PX = 1.0  # a view's image box against its canvas: no band inside the view
# E-STOP's left edge and bottom gap, then STOP's, in CSS px (the action bar's padding).
STOP_CORNER = [12.0, 8.0, 204.0, 8.0]
ICON_FORM_BELOW_PX = 1100  # the status bar's labels are icons on narrower screens
PINCH_ANCHOR_PX = 1.0  # image px: the point under a pinch's midpoint stays there


@pytest.fixture(scope="module")
def touch_page(browser: Any, sim: Any) -> Iterator[Any]:
    """The operator's station in a touch context (has_touch, is_mobile), resized per test."""
    width, height = LAYOUTS[0]
    viewport = {"width": width, "height": height}
    page = open_page(browser, sim.page_url("op"), viewport=viewport, has_touch=True, is_mobile=True)
    try:
        page.wait_for_function(  # both views showing their frames' age, as in use
            """() => ['left', 'right'].every((side) =>
                 document.getElementById(`age-${side}`).textContent.startsWith('frame age'))""",
            timeout=PAGE_READY_TIMEOUT_S * 1000,
        )
        yield page
    finally:
        page.context.close()


def resize(page: Any, width: int, height: int) -> None:
    """The viewport at ``width`` x ``height``, once both views are sized to it."""
    page.set_viewport_size({"width": width, "height": height})
    page.wait_for_function(
        """([w, h]) => window.innerWidth === w && window.innerHeight === h
             && [...document.querySelectorAll('.view')].every((f) => {
                  const c = f.querySelector('canvas').getBoundingClientRect();
                  const box = f.parentElement.getBoundingClientRect();
                  return c.width > 0 && c.right <= box.right + 1 && c.bottom <= box.bottom + 1;
                })""",
        arg=[width, height],
    )
    after_two_frames(page)


def after_two_frames(page: Any) -> None:
    """Once the page has drawn twice: what changed is on the glass."""
    page.evaluate("() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")


def through_the_drawer(page: Any, action: Callable[[], Any]) -> Any:
    """``action`` on the side panel, opening the drawer first where it is one (tablets);
    what it returns."""
    drawer = page.locator("#btn-drawer")
    opened = drawer.is_visible() and drawer.get_attribute("aria-expanded") == "false"
    if opened:
        drawer.click()
    try:
        return action()
    finally:
        if opened:
            page.locator("#btn-drawer-close").click()


def take_control_in_any_layout(page: Any) -> None:
    """Control for ``op``, through the drawer where the side panel is one."""
    through_the_drawer(page, lambda: take_control(page))


# Whether an element is what a finger at its centre would touch (JS, inside a function).
HIT = """
  const hit = (el) => { const r = el.getBoundingClientRect();
    const at = document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2);
    return at !== null && (at === el || el.contains(at)); };
"""
MEASURE = (
    "() => {"
    + HIT
    + """  const rect = (el) => { const r = el.getBoundingClientRect();
    return {x: r.x, y: r.y, w: r.width, h: r.height, right: r.right, bottom: r.bottom}; };
  const shown = (el) => el.offsetParent !== null && getComputedStyle(el).visibility !== 'hidden';
  const doc = document.documentElement;
  return {
    scroll: [doc.scrollWidth, doc.clientWidth, document.body.scrollWidth],
    bar: ((b) => [b.scrollWidth, b.clientWidth])(document.getElementById('status-bar')),
    stops: Object.fromEntries(['btn-stop', 'btn-estop'].map((id) => {
      const el = document.getElementById(id);
      return [id, {...rect(el), hit: hit(el)}]; })),
    values: [...document.querySelectorAll('#status-bar .stat')].map((s) => {
      const v = s.querySelector('.v');
      const k = s.querySelector('.k');
      return {id: s.id, text: v.textContent, scroll: v.scrollWidth, client: v.clientWidth,
              cell: rect(s), icon: getComputedStyle(k, '::before').maskImage,
              word: getComputedStyle(k, '::after').content}; }),
    views: [...document.querySelectorAll('.view')].map((f) => ({
      camera: f.dataset.camera, canvas: rect(f.querySelector('canvas')),
      wrap: rect(f.querySelector('.canvas-wrap')), hit: hit(f.querySelector('canvas'))})),
    small: [...document.querySelectorAll('button')].filter(shown)
      .map((b) => ({id: b.id || b.getAttribute('aria-label') || b.textContent, ...rect(b)}))
      .filter((b) => b.w < 48 - 0.5 || b.h < 48 - 0.5),
    banner: ((b) => b.hidden ? null : rect(b))(document.getElementById('fault-banner')),
  };
}"""
)


def measure(page: Any) -> dict:
    return js(page, MEASURE)


@pytest.mark.parametrize(("width", "height"), LAYOUTS, ids=[f"{w}x{h}" for w, h in LAYOUTS])
def test_each_layout_fits_the_screen_and_keeps_stop_in_reach(
    touch_page: Any, width: int, height: int, save_screenshot: Any
) -> None:
    page = touch_page
    resize(page, width, height)
    m = measure(page)
    doc_scroll, doc_client, body_scroll = m["scroll"]
    assert doc_scroll <= doc_client and body_scroll <= doc_client, (
        f"scrolls sideways: {m['scroll']}"
    )
    bar_scroll, bar_client = m["bar"]
    assert bar_scroll <= bar_client, f"the status bar overflows: {m['bar']}"

    for name, box in m["stops"].items():
        assert box["hit"], f"#{name} is covered at its centre"
        assert box["x"] >= 0 and box["right"] <= width, f"#{name} off the screen: {box}"
        assert box["y"] >= 0 and box["bottom"] <= height, f"#{name} off the screen: {box}"
        assert box["h"] >= STOP_MIN_HEIGHT_PX, f"#{name} is {box['h']:.0f} px tall"
    # The same place on every screen: measured from the bottom-left corner.
    stop, estop = m["stops"]["btn-stop"], m["stops"]["btn-estop"]
    corner = [estop["x"], height - estop["bottom"], stop["x"], height - stop["bottom"]]
    assert np.allclose(corner, STOP_CORNER, atol=SAME_PLACE_PX), (
        f"STOP and E-STOP moved: {corner} from the bottom-left corner, not {STOP_CORNER}"
    )

    for value in m["values"]:
        assert value["scroll"] <= value["client"], f"#{value['id']} cut: {value['text']!r}"
        cell = value["cell"]
        assert cell["x"] >= 0 and cell["right"] <= width, f"#{value['id']} off the bar: {cell}"
        if width < ICON_FORM_BELOW_PX:  # an icon for the label, no words
            icon = re.fullmatch(r'url\("(.+\.svg)"\)', value["icon"])
            assert icon, value
            served = page.request.get(icon[1])
            assert served.ok and served.headers["content-type"] == "image/svg+xml", icon[1]
            assert value["word"] == "none" or value["id"] == "status-link", value
        else:
            assert value["icon"] == "none", value  # the words: in full, or the short one
    assert not m["small"], f"controls under {TOUCH_TARGET_PX} px: {m['small']}"

    share = VIEW_SHARE_PORTRAIT if height > width else VIEW_SHARE_LANDSCAPE
    for view in m["views"]:
        canvas, wrap = view["canvas"], view["wrap"]
        assert canvas["w"] >= share * width, (
            f"the {view['camera']} view is {canvas['w']:.0f} px wide, under {share:.0%} of {width}"
        )
        assert abs(wrap["w"] - canvas["w"]) <= FIT_PX and abs(wrap["h"] - canvas["h"]) <= FIT_PX, (
            f"a band inside the {view['camera']} view: box {wrap}, image {canvas}"
        )
        assert canvas["right"] <= width and canvas["bottom"] <= height, view
        assert view["hit"], f"the {view['camera']} view is covered at its centre"
    save_screenshot(page, f"page-{width}x{height}")
    assert_side_panel_in_reach(page, width, height)


SIDE_PANEL = (
    "() => {"
    + HIT
    + """  const side = document.getElementById('side');
  return {scroll: [side.scrollHeight, side.clientHeight],
          out: [...side.querySelectorAll('button:not([hidden]), input')]
            .filter((b) => b.offsetParent !== null && !hit(b))
            .map((b) => b.id || b.getAttribute('aria-label') || b.textContent)};
}"""
)


def assert_side_panel_in_reach(page: Any, width: int, height: int) -> None:
    """The lock, the mode, every joint, the jaw and the tool: on the screen at once, with
    no scrolling, in the side column or in the open drawer."""
    side = through_the_drawer(page, lambda: js(page, SIDE_PANEL))
    scroll, client = side["scroll"]
    assert scroll <= client, f"the side panel scrolls at {width}x{height}: {scroll} > {client} px"
    assert not side["out"], f"side panel controls not on the screen: {side['out']}"


TAPPED = [(w, h, 1) for w, h in LAYOUTS] + [(w, h, 2) for w, h in LAYOUTS] + [(1024, 768, 4)]


def zoom_on_the_taps(page: Any, cameras: Any, pose: np.ndarray, zoom: float) -> None:
    """Each view zoomed ``zoom`` times on the middle of the points that will be tapped."""
    for side, points in ideal_taps(cameras, pose).items():
        u, v = np.mean(list(points.values()), axis=0)
        js(page, "([c, z, u, v]) => window.uw3hil.zoomView(c, z, u, v)", [side, zoom, u, v])
    assert js(page, "() => window.uw3hil.zoomOf('left')") == pytest.approx(zoom)


@pytest.mark.parametrize(
    ("width", "height", "zoom"), TAPPED, ids=[f"{w}x{h}-{z}x" for w, h, z in TAPPED]
)
def test_tapping_the_truth_estimates_it_in_each_layout(
    touch_page: Any, sim: Any, cameras: Any, scene: Any, width: int, height: int, zoom: float
) -> None:
    """Taps on the projected truth land on the exact image pixels at any zoom (tap_pose
    checks each marker to 0.05 px), and the estimate from them is the truth."""
    page = touch_page
    resize(page, width, height)
    take_control_in_any_layout(page)
    grasp = handle_grasp_pose(scene, np.array(sim.truth()["world"]["tool"]["pose"]))
    zoom_on_the_taps(page, cameras, grasp, zoom)
    try:
        target = tap_pose(page, cameras, grasp)
    finally:
        zoom_on_the_taps(page, cameras, grasp, 1)
    mm, deg = frame_error(target["position_m"], np.array(target["rotation"]), grasp)
    assert mm < ESTIMATE_POSITION_TOLERANCE_MM, f"estimate {mm:.1f} mm from the handle"
    assert deg < ESTIMATE_ROTATION_TOLERANCE_DEG, f"estimate {deg:.2f} deg off the handle"
    assert_estimate_text(page.locator("#estimate-info").inner_text(), grasp)


def touch(cdp: Any, kind: str, points: list[tuple[float, float]]) -> None:
    cdp.send(
        "Input.dispatchTouchEvent",
        {
            "type": kind,
            "touchPoints": [{"x": x, "y": y, "id": i} for i, (x, y) in enumerate(points)],
        },
    )


def test_a_pinch_zooms_the_view_and_places_no_point(touch_page: Any) -> None:
    """Two fingers on the left view spread apart: the view zooms about their midpoint (the
    image point under it stays under it) and neither finger places a point."""
    page = touch_page
    resize(page, 1024, 768)
    if page.locator("#btn-clear-taps").is_enabled():
        page.locator("#btn-clear-taps").click()
    box = page.locator("#view-left").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    under = js(page, "([x, y]) => window.uw3hil.clientToImage('left', x, y)", [cx, cy])
    cdp = page.context.new_cdp_session(page)
    try:
        touch(cdp, "touchStart", [(cx - 20, cy)])
        touch(cdp, "touchStart", [(cx - 20, cy), (cx + 20, cy)])
        for step in range(1, 9):
            touch(cdp, "touchMove", [(cx - 20 - 5 * step, cy), (cx + 20 + 5 * step, cy)])
        touch(cdp, "touchEnd", [])
        zoomed = js(page, "() => window.uw3hil.zoomOf('left')")
        after = js(page, "([x, y]) => window.uw3hil.clientToImage('left', x, y)", [cx, cy])
    finally:
        js(page, "() => window.uw3hil.zoomView('left', 1, 0, 0)")
        cdp.detach()
    assert zoomed == pytest.approx(3.0, rel=0.05), f"zoom {zoomed} after spreading 40 to 120 px"
    assert np.allclose(list(after.values()), list(under.values()), atol=PINCH_ANCHOR_PX), (
        f"the point under the fingers moved from {under} to {after}"
    )
    taps = js(page, "() => window.uw3hil.taps.left")
    assert not any(taps.values()), f"a pinch placed a point: {taps}"


def tap_touch(cdp: Any, x: float, y: float) -> None:
    touch(cdp, "touchStart", [(x, y)])
    touch(cdp, "touchEnd", [])


def test_a_double_tap_zooms_in_and_out_and_places_no_point(touch_page: Any) -> None:
    page = touch_page
    resize(page, 1024, 768)
    if page.locator("#btn-clear-taps").is_enabled():
        page.locator("#btn-clear-taps").click()
    box = page.locator("#view-right").bounding_box()
    x, y = box["x"] + box["width"] * 0.3, box["y"] + box["height"] * 0.6
    under = js(page, "([x, y]) => window.uw3hil.clientToImage('right', x, y)", [x, y])
    cdp = page.context.new_cdp_session(page)
    try:
        for _ in range(2):
            tap_touch(cdp, x, y)
        zoomed = js(page, "() => window.uw3hil.zoomOf('right')")
        after = js(page, "([x, y]) => window.uw3hil.clientToImage('right', x, y)", [x, y])
        taps = js(page, "() => window.uw3hil.taps.right")
        for _ in range(2):
            tap_touch(cdp, x, y)
        back = js(page, "() => window.uw3hil.zoomOf('right')")
    finally:
        js(page, "() => window.uw3hil.zoomView('right', 1, 0, 0)")
        cdp.detach()
    assert zoomed == pytest.approx(3.0), f"zoom {zoomed} after a double tap"
    assert np.allclose(list(after.values()), list(under.values()), atol=PINCH_ANCHOR_PX), (
        f"the tapped point moved from {under} to {after}"
    )
    assert not any(taps.values()), f"a double tap placed a point: {taps}"
    assert back == 1, f"zoom {back} after a second double tap"


def test_turning_the_screen_keeps_the_taps_the_estimate_and_the_preview(
    touch_page: Any, cameras: Any
) -> None:
    """Landscape to portrait and back: the points stay on their image pixels, the markers
    on them, the estimate stays, and so does the previewed path, drawn on both views."""
    page = touch_page
    resize(page, 1024, 768)
    through_the_drawer(page, lambda: ready_to_move(page, "assist"))
    target = tap_pose(page, cameras, DEFAULT_OBJECT)
    js(page, "() => { window.uw3hil.preview = null; }")
    click(page, "#btn-plan")
    preview = wait_until(
        lambda: state(page)["pending_plan"] and js(page, "() => window.uw3hil.preview"),
        UI_TIMEOUT_S,
        "the preview of the pending plan",
        page=page,
    )
    taps = js(page, "() => window.uw3hil.taps")
    for width, height in ((800, 1280), (1024, 768)):
        resize(page, width, height)
        assert js(page, "() => window.uw3hil.taps") == taps, f"the taps changed at {width}"
        assert js(page, "() => window.uw3hil.target.position_m") == target["position_m"]
        assert js(page, "() => window.uw3hil.preview") == preview, f"the preview went at {width}"
        assert state(page)["pending_plan"], f"the plan was dropped at {width}"
        assert_preview_drawn(page, preview)
        for side in SIDES:
            for key, uv in taps[side].items():
                x, y = image_to_client(page, side, uv)
                hit = js(page, "([x, y]) => document.elementFromPoint(x, y)?.id", [x, y])
                assert hit == f"view-{side}", f"{side} {key.upper()} off its view at {width}"


def test_on_a_dense_screen_the_views_are_drawn_sharp_and_taps_still_land(
    browser: Any, sim: Any, cameras: Any, scene: Any
) -> None:
    """At two device pixels a CSS pixel, each view's buffer has at least as many pixels as
    the view has on the glass (a whole multiple of the camera's), and taps land exactly."""
    page = open_page(
        browser,
        sim.page_url("op"),
        viewport={"width": 1024, "height": 768},
        device_scale_factor=2,
        has_touch=True,
    )
    try:
        resize(page, 1024, 768)
        for side in SIDES:
            buffer, css = js(
                page,
                """(id) => { const c = document.getElementById(id);
                     return [c.width, c.getBoundingClientRect().width]; }""",
                f"view-{side}",
            )
            width = getattr(cameras, side).width
            assert buffer >= 2 * css - 1, f"{side}: a {buffer} px buffer for {2 * css:.0f} px"
            assert buffer % width == 0, f"{side}: {buffer} px, not a multiple of {width}"
        take_control_in_any_layout(page)
        grasp = handle_grasp_pose(scene, np.array(sim.truth()["world"]["tool"]["pose"]))
        target = tap_pose(page, cameras, grasp)
        moved_to_a_plain_screen(page, cameras)
    finally:
        page.context.close()
    mm, deg = frame_error(target["position_m"], np.array(target["rotation"]), grasp)
    assert mm < ESTIMATE_POSITION_TOLERANCE_MM, f"estimate {mm:.1f} mm from the handle"
    assert deg < ESTIMATE_ROTATION_TOLERANCE_DEG, f"estimate {deg:.2f} deg off the handle"


def moved_to_a_plain_screen(page: Any, cameras: Any) -> None:
    """The window on a screen of one device pixel a CSS pixel, at the same size (no resize
    event): the views' buffers follow the density, down to the camera's own resolution."""
    cdp = page.context.new_cdp_session(page)
    try:
        cdp.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": 1024, "height": 768, "deviceScaleFactor": 1, "mobile": False},
        )
        page.wait_for_function(
            """(widths) => window.devicePixelRatio === 1 && Object.entries(widths).every(
                 ([side, w]) => document.getElementById(`view-${side}`).width === w)""",
            arg={side: getattr(cameras, side).width for side in SIDES},
        )
    finally:
        cdp.detach()


CLOCK_SKEW_MS = 5000  # this browser's clock ahead of the backend's
FRESH_MS = 1000.0  # the page itself marks an older frame "bad"
SKEW_CLOCK = f"""(() => {{ const now = Date.now.bind(Date);
  Date.now = () => now() + {CLOCK_SKEW_MS}; }})()"""


def test_a_browser_clock_ahead_of_the_backend_leaves_frame_ages_true(
    browser: Any, sim: Any
) -> None:
    """With this browser's clock 5 s ahead, frames still count as fresh: their age is the
    backend's at relay plus the time since arrival here, not a difference of two clocks."""
    page = open_page(browser, sim.page_url("op"), init_script=SKEW_CLOCK)
    try:
        page.wait_for_function(
            f"""() => ['left', 'right'].every((side) => {{
                  const text = document.getElementById(`age-${{side}}`).textContent;
                  const m = text.match(/^frame age (\\d+) ms/);
                  return m && Number(m[1]) < {FRESH_MS}; }})""",
            timeout=PAGE_READY_TIMEOUT_S * 1000,
        )
        stale = js(page, "() => window.uw3hil.stats.video.stale")
        drawn = js(page, "() => window.uw3hil.stats.frames")
    finally:
        page.context.close()
    assert all(drawn.values()), f"no frames drawn: {drawn}"
    assert stale["arrival"] == 0, f"frames dropped as too old on arrival: {stale}"


CANVAS_LOOK = """(id) => {
  const c = document.getElementById(id);
  const px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const band = Math.round(c.height * 0.12); // the top, where STALE is written
  let sum = 0, red = 0;
  for (let i = 0; i < px.length; i += 4) {
    sum += px[i] + px[i + 1] + px[i + 2];
    const top = i / 4 / c.width < band;
    if (top && px[i] > 220 && px[i + 1] > 100 && px[i + 1] < 180 && px[i + 2] > 100
        && px[i + 2] < 180) red += 1;
  }
  return {mean: sum / (px.length / 4) / 3, red};
}"""
DIMMED = (0.35, 0.65)  # a stale picture's brightness against the fresh one's (half)
STALE_LABEL_PX = 30  # pixels of the label's colour at the top of the view, at least


def test_a_stale_view_is_dimmed_and_marked_on_the_canvas(browser: Any, sim: Any) -> None:
    """Frames stop coming to this page (it asks the backend for no video): once the last
    one is older than the age limit, the picture itself is dimmed and says STALE."""
    page = open_page(browser, sim.page_url("watch"))
    try:
        page.wait_for_function("() => window.uw3hil.stats.frames.left > 0")
        fresh = js(page, CANVAS_LOOK, "view-left")
        js(page, """() => window.uw3hil.ws.send(JSON.stringify({type: 'video', enabled: false}))""")
        page.wait_for_function(
            "() => document.querySelector('.view[data-camera=left]').dataset.stale === 'true'",
            timeout=PAGE_READY_TIMEOUT_S * 1000,
        )
        after_two_frames(page)
        stale = js(page, CANVAS_LOOK, "view-left")
    finally:
        page.context.close()
    ratio = stale["mean"] / fresh["mean"]
    assert DIMMED[0] < ratio < DIMMED[1], f"stale brightness {ratio:.2f} of the fresh picture's"
    assert stale["red"] >= STALE_LABEL_PX > fresh["red"], f"no STALE drawn: {stale}, {fresh}"
