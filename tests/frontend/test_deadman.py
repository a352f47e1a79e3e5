"""The page's deadman holds whatever the inputs do (findings 18-22 of the security
review): a gamepad that goes away, blur, a hidden page and a lost link end a jog and latch
it until the input is let go; a failed send leaves no timer behind; STOP and E-STOP keys
work whatever has focus; E-STOP goes over both channels at once. The emulator's truth
says whether the arm moved."""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.frontend.test_page import (
    UI_TIMEOUT_S,
    assert_stays_still,
    js,
    ready_to_move,
    state,
    truth_moving,
    truth_still,
    wait_until,
)

# A fake gamepad the page polls through navigator.getGamepads (Chromium has no pads
# headless). window.__pad.axes[0] is joint 1's stick; window.__pad.connected says it is there.
FAKE_PAD = """() => {
  window.__pad = {index: 0, connected: true, axes: [0, 0, 0, 0],
                  buttons: Array.from({length: 17}, () => ({pressed: false, value: 0}))};
  navigator.getGamepads = () => (window.__pad.connected ? [window.__pad] : [null]);
}"""
STICK = 0.6  # well past the dead zone, a moderate speed


def jog_ready(page: Any, sim: Any) -> None:
    ready_to_move(page, "teleop")
    wait_until(lambda: truth_still(sim), UI_TIMEOUT_S, "the arm at rest", page=page)


def moves(page: Any, sim: Any, what: str) -> None:
    wait_until(lambda: truth_moving(sim), UI_TIMEOUT_S, what, page=page)


def stops_and_stays(page: Any, sim: Any, what: str) -> None:
    wait_until(lambda: truth_still(sim), UI_TIMEOUT_S, what, page=page)
    assert_stays_still(sim)


def repeat_key(page: Any, code: str, times: int = 8) -> None:
    """A held key's auto-repeat, as the browser sends it while the key stays down."""
    for _ in range(times):
        js(
            page,
            "(code) => document.dispatchEvent(new KeyboardEvent('keydown',"
            " {code, key: 'q', repeat: true, bubbles: true}))",
            code,
        )
        page.wait_for_timeout(50)


@pytest.fixture
def page(operator_page: Any, sim: Any) -> Any:
    jog_ready(operator_page, sim)
    yield operator_page
    operator_page.keyboard.up("KeyQ")
    js(operator_page, "() => { if (window.__pad) window.__pad.axes[0] = 0; }")
    operator_page.locator("#btn-stop").click()


def test_a_gamepad_that_goes_away_mid_jog_stops_the_arm_for_good(page: Any, sim: Any) -> None:
    js(page, FAKE_PAD)
    js(page, f"() => {{ window.__pad.axes[0] = {STICK}; }}")
    moves(page, sim, "joint 1 to move under the stick")
    js(page, "() => { window.__pad.connected = false; }")  # unplugged, stick still pushed
    stops_and_stays(page, sim, "the arm to stop once the pad is gone")
    js(page, "() => { window.__pad.connected = true; }")  # back, the stick still pushed
    assert_stays_still(sim)
    js(page, "() => { window.__pad.axes[0] = 0; }")  # let go ...
    page.wait_for_timeout(300)
    js(page, f"() => {{ window.__pad.axes[0] = {STICK}; }}")  # ... and a new push moves
    moves(page, sim, "a new push of the stick to move the arm")


@pytest.mark.parametrize("loss", ["blur", "hidden", "link"])
def test_losing_focus_or_the_link_latches_a_held_key(page: Any, sim: Any, loss: str) -> None:
    page.keyboard.down("KeyQ")
    moves(page, sim, "joint 1 to move while Q is held")
    if loss == "blur":
        js(page, "() => window.dispatchEvent(new Event('blur'))")
    elif loss == "hidden":
        js(
            page,
            "() => { Object.defineProperty(document, 'hidden', {value: true, configurable: true});"
            " document.dispatchEvent(new Event('visibilitychange')); }",
        )
    else:
        js(page, "() => window.uw3hil.ws.close()")
    stops_and_stays(page, sim, f"the arm to stop on {loss}")
    if loss == "hidden":
        js(page, "() => { delete document.hidden; }")
    if loss == "link":
        wait_until(lambda: js(page, "() => window.uw3hil.linkUp"), UI_TIMEOUT_S, "the link back")
    repeat_key(page, "KeyQ")  # the key is still down: its auto-repeat must not restart it
    assert_stays_still(sim)
    page.keyboard.up("KeyQ")


def test_a_failed_send_leaves_no_timer_sending(page: Any) -> None:
    js(
        page,
        """() => {
          const ws = window.uw3hil.ws, send = ws.send.bind(ws);
          window.__teleops = 0; window.__fail = true;
          ws.send = (text) => {
            if (JSON.parse(text).type === 'teleop') {
              if (window.__fail) { window.__fail = false; throw new Error('socket full'); }
              window.__teleops += 1;
            }
            return send(text);
          };
        }""",
    )
    page.keyboard.down("KeyQ")  # its first send fails: the jog ends at once
    page.keyboard.up("KeyQ")
    page.wait_for_timeout(200)
    sent = js(page, "() => window.__teleops")
    page.wait_for_timeout(1000)
    assert js(page, "() => window.__teleops") - sent == 0, "a timer kept sending teleop"


@pytest.mark.parametrize(("keys", "expected"), [("Space", "HOLD"), ("Shift+Space", "ESTOP")])
def test_the_stop_keys_work_with_the_speed_slider_focused(
    page: Any, sim: Any, keys: str, expected: str
) -> None:
    page.keyboard.down("KeyQ")
    moves(page, sim, "joint 1 to move while Q is held")
    page.locator("#jog-speed").focus()  # Q stays down: only the stop key can end it
    page.keyboard.press(keys)
    if expected == "ESTOP":
        wait_until(lambda: sim.truth()["controller_state"] == "ESTOP", UI_TIMEOUT_S, "the e-stop")
    else:
        wait_until(lambda: state(page)["activity"] == "hold", UI_TIMEOUT_S, "the stop")
    stops_and_stays(page, sim, f"the arm to stop on {keys}, Q still held")
    assert truth_still(sim), sim.truth()["joint_speeds_rad_s"]
    if expected == "ESTOP":
        assert sim.truth()["controller_state"] == "ESTOP"
    else:
        assert state(page)["activity"] == "hold"
    page.keyboard.up("KeyQ")


def test_estop_goes_over_rest_at_once_too(page: Any, sim: Any) -> None:
    posted: list[float] = []
    page.on(
        "request",
        lambda request: (
            request.method == "POST"
            and request.url.endswith("/api/v1/estop")
            and posted.append(time.monotonic())
        ),
    )
    pressed = time.monotonic()
    page.locator("#btn-estop").dispatch_event("pointerdown")
    wait_until(lambda: posted, UI_TIMEOUT_S, "a REST e-stop")
    # The WebSocket's ack comes within a few ms; the old page only used REST 600 ms after
    # no ack came. Sent with the socket's, the REST one leaves at once.
    assert posted[0] - pressed < 0.5, f"REST e-stop {posted[0] - pressed:.2f} s after the press"
    wait_until(lambda: sim.truth()["controller_state"] == "ESTOP", UI_TIMEOUT_S, "the e-stop")
