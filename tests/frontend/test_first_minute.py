"""A newcomer's first minute: the rig as shipped (none of the page tests' settings), the
page opened, and for 30 s no fault banner and both camera views fresh, as the page itself
shows them. A functional check: how fast frames come is `uw3hil bench`'s business."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import pytest

from protocol.timing import wait_until
from rig.browser import chromium_executable, open_page
from rig.processes import make_tokens, running_sim

pytestmark = [
    pytest.mark.browser,
    pytest.mark.processes,
    pytest.mark.skipif(
        chromium_executable() is None, reason="no Chromium (apt-get install chromium)"
    ),
]

WATCH_S = 30.0
FIRST_FRAME_S = 20.0  # both views show a frame this soon after the page is ready
FRESH_MS = 1000.0  # the page itself marks an older frame "bad"
LOOK_EVERY_S = 0.25  # how often the watch reads the page
CAMERAS = ("left", "right")


def frame_ages_ms(page: Any) -> dict[str, float | None]:
    """The frame age each view's label shows ("frame age 85 ms"), None before video."""
    ages = {}
    for name in CAMERAS:
        match = re.search(r"frame age (\d+(?:\.\d+)?)", page.locator(f"#age-{name}").inner_text())
        ages[name] = float(match.group(1)) if match else None
    return ages


def test_a_fresh_rig_shows_no_fault_and_live_video(browser: Any, tmp_path: Path) -> None:
    tokens = make_tokens(("op", "operator"))
    with running_sim(tmp_path, tokens) as rig:
        page = open_page(browser, rig.page_url("op"))
        try:
            both = wait_until(lambda: None not in frame_ages_ms(page).values(), FIRST_FRAME_S, 0.2)
            assert both, f"no video on the page after {FIRST_FRAME_S:.0f} s: {frame_ages_ms(page)}"
            end, worst = time.monotonic() + WATCH_S, dict.fromkeys(CAMERAS, 0.0)
            while time.monotonic() < end:
                banner = page.locator("#fault-banner")
                assert banner.is_hidden(), f"a fault on a fresh rig: {banner.inner_text()}"
                for name, age in frame_ages_ms(page).items():
                    assert age is not None, f"the {name} view lost its video"
                    worst[name] = max(worst[name], age)
                time.sleep(LOOK_EVERY_S)
            assert all(age < FRESH_MS for age in worst.values()), f"stale frames: {worst}"
            assert not rig.dead(), f"a program of the rig exited: {rig.dead()}"
        finally:
            page.context.close()
