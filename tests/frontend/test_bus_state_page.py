"""The page when the CAN bus goes bus-off: the CAN link cell shows the state word and the
error frames (red while BUS-OFF), the fault banner names the fault and the bus's state
now, and after the bus is back the banner stays until Enable / reset. A rig of its own
without cameras (nothing here is about video), the loopback bus server failing on
purpose (rig/bus_faults.py), real Chromium."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from protocol.timing import wait_until
from rig import bus_faults
from rig.browser import chromium_executable
from rig.processes import TOLERANT_SETTINGS, Rig, RigOptions, running_rig

pytestmark = [
    pytest.mark.browser,
    pytest.mark.processes,
    pytest.mark.skipif(
        chromium_executable() is None, reason="no Chromium (apt-get install chromium)"
    ),
]

SHOWN_TIMEOUT_S = 15.0  # functional: the page shows it at all
BUS_OFF_S = 4.0


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory, tokens: dict) -> Iterator[Rig]:
    """This module's rig: the backend without cameras (the subject is the status bar)."""
    options = RigOptions(
        backend=True,
        tokens=tokens,
        workdir=tmp_path_factory.mktemp("bus-page"),
        settings=TOLERANT_SETTINGS,
    )
    with running_rig(options) as running:
        yield running


def link_cell(page: Any) -> tuple[str, str, str]:
    """The CAN link cell: its label line (with the state word), its value, its level."""
    cell = page.locator("#status-link")
    level = cell.get_attribute("data-level") or ""
    return cell.locator(".k").inner_text(), cell.locator(".v").inner_text(), level


def shown(predicate, timeout: float = SHOWN_TIMEOUT_S) -> bool:
    return wait_until(predicate, timeout, 0.1)


def test_bus_off_is_shown_in_the_link_cell_and_the_banner_until_enable(
    operator_page: Any, sim: Rig, save_screenshot
) -> None:
    page = operator_page
    assert shown(lambda: link_cell(page)[0] == "CAN link · ERROR-ACTIVE"), link_cell(page)
    assert page.locator("#fault-banner").is_hidden()
    page.locator("#btn-control").click()  # take control: Enable needs it
    assert shown(lambda: page.locator("#btn-control").inner_text() == "Release control")
    bus_faults.inject("bus-off", BUS_OFF_S, sim.channel)
    assert shown(lambda: link_cell(page)[0] == "CAN link · BUS-OFF"), link_cell(page)
    _, text, level = link_cell(page)
    assert level == "bad" and text.startswith("down") and text.endswith(" err"), text
    banner = page.locator("#fault-banner")
    assert banner.is_visible()
    fault = page.locator("#fault-text").inner_text()
    assert fault.startswith("Fault (CAN bus now BUS-OFF, "), fault
    assert "CAN bus-off" in fault, fault
    assert "error frames" in fault
    assert "Enable is refused" in page.locator("#fault-hint").inner_text()
    shot = save_screenshot(page, "bus-off")
    # Back: error-active again, the banner stays (nothing resumes) and says so.
    assert shown(lambda: link_cell(page)[1].startswith("ok"), BUS_OFF_S + SHOWN_TIMEOUT_S)
    assert link_cell(page)[0] == "CAN link · ERROR-ACTIVE"
    assert link_cell(page)[2] == "ok"
    assert banner.is_visible()
    assert "CAN bus now ERROR-ACTIVE" in page.locator("#fault-text").inner_text()
    assert "press Enable" in page.locator("#fault-hint").inner_text()
    page.locator("#btn-fault-enable").click()
    assert shown(lambda: banner.is_hidden()), page.locator("#fault-text").inner_text()
    assert Path(shot).stat().st_size > 0
