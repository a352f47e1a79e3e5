"""The status bar's "what to do next" for the controller's latched states."""

from __future__ import annotations

import pytest

from backend.api.station import hint


def state(controller_state: str, fault_code: str = "NONE", fault: str | None = None) -> dict:
    return {
        "link": {"status": "ok"},
        "controller": {"state": controller_state, "fault_code": fault_code},
        "fault": fault,
        "cameras": {},
        "control": {"holder": "op"},
    }


def test_a_second_sender_is_named_and_the_way_out_given():
    text = hint(state("FAULT", "COMMAND_SEQUENCE", fault="controller FAULT"))
    assert "second sender" in text and "Enable / reset" in text


@pytest.mark.parametrize("latched", ["ESTOP", "WATCHDOG", "FAULT"])
def test_other_latched_states_say_how_to_clear_them(latched):
    text = hint(state(latched))
    assert latched in text and "Enable / reset" in text and "second sender" not in text
