"""Debian's Chromium through Playwright (Playwright's own browser download is not used),
and the operator page opened in it: what the benchmarks and the page's tests drive."""

from __future__ import annotations

import os
import shutil
from typing import Any

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage")
VIEWPORT = {"width": 1280, "height": 800}
PAGE_READY_TIMEOUT_S = 60.0


def chromium_executable() -> str | None:
    """Debian's chromium (Playwright's own browser download is not used), or None."""
    if os.access(CHROMIUM, os.X_OK):
        return CHROMIUM
    return shutil.which("chromium")


def launch_chromium(playwright: Any) -> Any:
    """Headless Chromium through Playwright; raises RuntimeError when there is none."""
    executable = chromium_executable()
    if executable is None:
        raise RuntimeError(
            f"no Chromium: neither {CHROMIUM} nor `chromium` on PATH (apt-get install chromium)"
        )
    return playwright.chromium.launch(
        executable_path=executable, args=list(CHROMIUM_ARGS), headless=True
    )


def open_page(browser: Any, url: str, init_script: str | None = None, **context: Any) -> Any:
    """A fresh context (1280x800 unless ``context`` says otherwise: Playwright's
    `new_context` options) with the page at ``url``, once `window.uw3hil.ready`."""
    context = browser.new_context(**{"viewport": VIEWPORT, **context})
    if init_script:
        context.add_init_script(init_script)
    page = context.new_page()
    page.goto(url, timeout=PAGE_READY_TIMEOUT_S * 1000)
    page.wait_for_function(
        "() => window.uw3hil && window.uw3hil.ready && window.uw3hil.state",
        timeout=PAGE_READY_TIMEOUT_S * 1000,
    )
    return page
