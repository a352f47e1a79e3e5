"""The trials page in a real browser (Debian's Chromium through Playwright), against the
real app served by uvicorn on a free port: Table 3, the figure, the list, start and abort,
and the step shown moving on when a switch event arrives."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import uvicorn

from backend.api.app import create_app
from backend.api.models import TeleopIn
from protocol.timing import wait_until
from rig.processes import free_port

from .conftest import TOKENS, paper_like_trials

pytestmark = pytest.mark.browser
TIMEOUT_MS = 60_000  # a page on a busy two-core machine


@pytest.fixture
def served(api) -> Iterator[tuple[str, Any]]:
    port = free_port()
    config = uvicorn.Config(create_app(api.station), host="127.0.0.1", port=port, log_level="error")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_until(lambda: server.started or not thread.is_alive(), 30.0, 0.05)
    assert server.started, "uvicorn did not start (within 30 s, or its thread ended)"
    try:
        yield f"http://127.0.0.1:{port}", api
    finally:
        server.should_exit = True
        thread.join(timeout=10)


@pytest.fixture
def chromium() -> Iterator[Any]:
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed")
    from rig.browser import launch_chromium

    with sync_api.sync_playwright() as playwright:
        try:
            browser = launch_chromium(playwright)
        except RuntimeError as exc:
            pytest.skip(str(exc))
        try:
            yield browser
        finally:
            browser.close()


def open_trials(chromium: Any, url: str, token: str) -> Any:
    page = chromium.new_context(viewport={"width": 1280, "height": 800}).new_page()
    page.goto(f"{url}/trials.html#token={token}", timeout=TIMEOUT_MS)
    page.wait_for_selector("body[data-ready=true]", timeout=TIMEOUT_MS)
    return page


def cells(page: Any, selector: str) -> list[str]:
    return [text.strip() for text in page.locator(selector).all_inner_texts()]


def test_the_report_start_a_step_and_abort(served, chromium):
    url, api = served
    api.recorder.store.insert_many(paper_like_trials())
    page = open_trials(chromium, url, TOKENS["op"][1])
    assert "token=" not in page.url  # auth.js takes it out of the address bar
    page.wait_for_selector("#table3-body tr[data-step=total]", timeout=TIMEOUT_MS)
    approaching = cells(page, "#table3-body tr[data-step=approaching] td")
    assert approaching[:3] == ["approaching", "32.41", "26.38"]
    assert cells(page, "#table3-body tr[data-step=total] td")[1] == "130.92"
    assert "12 (operator, set) pair(s)" in page.inner_text("#table3-notes")
    page.wait_for_function(
        "() => document.getElementById('boxplot').naturalWidth > 0", timeout=TIMEOUT_MS
    )
    assert page.locator("#trials-list tr").count() == 24

    page.fill("#trial-operator", "carl")
    page.fill("#trial-set", "7")
    page.check("input[name=mode][value=assisted]")
    page.click("#btn-trial-start")
    page.wait_for_function(
        "() => document.getElementById('trial-current').dataset.state === 'running'",
        timeout=TIMEOUT_MS,
    )
    assert "carl, set 7, assisted: approaching" in page.inner_text("#trial-current-title")
    assert page.is_disabled("#btn-trial-start")

    params = TeleopIn(velocities_rad_s=[0.0] * 6, jaw="open").model_dump()
    api.recorder.on_command("teleop", params, "ok", time.time())
    page.wait_for_selector(
        "#trial-steps span[data-step=seizing][data-state=now]", timeout=TIMEOUT_MS
    )
    assert page.get_attribute("#trial-steps span[data-step=approaching]", "data-state") == "done"

    page.fill("#abort-reason", "the <b>jaw</b> slipped")
    page.click("#btn-trial-abort")
    page.wait_for_selector("#trials-list tr[data-status=aborted]", timeout=TIMEOUT_MS)
    newest = cells(page, "#trials-list tr:first-child td")
    assert newest[1] == "carl" and newest[5] == "aborted"
    assert newest[-1] == "the <b>jaw</b> slipped"  # shown as text, never as markup
    assert page.locator("#trials-list b").count() == 0
    assert api.recorder.current is None


def test_a_viewer_is_told_why_it_may_not_start(served, chromium):
    url, _ = served
    page = open_trials(chromium, url, TOKENS["viewer"][1])
    page.fill("#trial-operator", "dora")
    page.click("#btn-trial-start")
    page.wait_for_selector("#trials-message[data-kind=error]", timeout=TIMEOUT_MS)
    assert "starting a trial is not allowed for role 'viewer'" in page.inner_text("#trials-message")


def test_a_refused_token_brings_up_the_token_form(served, chromium):
    url, _ = served
    page = chromium.new_context().new_page()
    page.goto(f"{url}/trials.html#token=not-a-token-at-all-000", timeout=TIMEOUT_MS)
    page.wait_for_selector("#token-form:not([hidden])", timeout=TIMEOUT_MS)
    page.fill("#token-input", TOKENS["op"][1])
    page.click("#token-submit")
    page.wait_for_selector("body[data-ready=true]", timeout=TIMEOUT_MS)
    assert page.locator("#token-form").is_hidden(), "the form stayed up after a good token"
