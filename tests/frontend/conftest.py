"""Fixtures of the page's browser tests: one `uw3hil sim` (bus server, emulator with both
cameras, backend with the API and the page) as separate OS processes for the whole run,
and Debian's Chromium driven through Playwright, at 1280x800.

Three principals, with tokens made for the run: ``op`` (the operator at the station),
``co`` (a second operator, not in control) and ``watch`` (a viewer)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from emulator.config import EmulatorConfig
from emulator.world.config import SceneConfig
from protocol.cameras import Cameras
from protocol.config import load_section
from rig.browser import launch_chromium, open_page
from rig.processes import ApiToken, Rig, make_tokens, running_sim

# Fewer camera frames than the rig's 20/s: on two shared cores the renderer, the relay and
# a browser decoding up to three pages' streams would otherwise leave the page too little
# CPU to answer taps promptly. Nothing here measures the frame rate (`uw3hil bench` does,
# at the configured one).
PAGE_TEST_SETTINGS = {"UW3HIL_EMULATOR__VIDEO__FPS": "8"}
SCREENSHOT_DIR_ENV = "UW3HIL_SCREENSHOT_DIR"
SCREENSHOT_TIMEOUT_MS = 90_000  # a page repainting two videos on a busy machine is slow


@pytest.fixture(scope="module")
def tokens() -> dict[str, ApiToken]:
    return make_tokens(("op", "operator"), ("co", "operator"), ("watch", "viewer"))


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory, tokens: dict[str, ApiToken]) -> Iterator[Rig]:
    with running_sim(tmp_path_factory.mktemp("sim"), tokens, settings=PAGE_TEST_SETTINGS) as rig:
        yield rig


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed")
    with sync_api.sync_playwright() as playwright:
        chromium = launch_chromium(playwright)
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture(scope="module")
def operator_page(browser: Any, sim: Rig) -> Iterator[Any]:
    """The station of ``op``, open for the whole run (taps, target and control persist)."""
    page = open_page(browser, sim.page_url("op"))
    try:
        yield page
    finally:
        page.context.close()


@pytest.fixture
def second_station(browser: Any, sim: Rig) -> Iterator[Any]:
    """Opens another station (its own browser context) with the token of a principal.
    Its video is switched off (`{"type": "video", "enabled": false}` on its WebSocket):
    these stations only stop, and two cores do not decode three pairs of streams well."""
    pages = []

    def open_station(name: str) -> Any:
        page = open_page(browser, sim.page_url(name))
        page.evaluate(
            "() => window.uw3hil.ws.send(JSON.stringify({type: 'video', enabled: false}))"
        )
        pages.append(page)
        return page

    try:
        yield open_station
    finally:
        for page in pages:
            page.context.close()


@pytest.fixture(scope="module")
def cameras() -> Cameras:
    return load_section("cameras", Cameras)


@pytest.fixture(scope="module")
def scene() -> SceneConfig:
    return load_section("emulator", EmulatorConfig).scene


@pytest.fixture
def save_screenshot(tmp_path: Path):
    """Full-page screenshot into the test's tmp dir and, when $UW3HIL_SCREENSHOT_DIR is
    set, there too (``UW3HIL_SCREENSHOT_DIR=docs/images`` refreshes the docs' images)."""

    def save(page: Any, name: str) -> Path:
        path = tmp_path / f"{name}.png"
        page.screenshot(path=str(path), full_page=True, timeout=SCREENSHOT_TIMEOUT_MS)
        if target := os.environ.get(SCREENSHOT_DIR_ENV):
            Path(target).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, Path(target) / path.name)
        return path

    return save
