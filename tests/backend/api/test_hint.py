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


@pytest.mark.parametrize(
    ("bus_state", "fault_code", "says"),
    [
        ("BUS-OFF", "bus_off", "Enable is refused until the bus is back"),
        ("BUS-OFF", None, "BUS-OFF"),
        ("ERROR-PASSIVE", "bus_error_passive", "Enable / reset resumes"),
        ("ERROR-ACTIVE", "bus_off", "the CAN bus is back (ERROR-ACTIVE): press Enable"),
    ],
)
def test_the_can_bus_state_says_when_enable_can_resume(bus_state, fault_code, says):
    given = state("WATCHDOG", fault="CAN bus-off" if fault_code else None)
    given["link"] = {"status": "down" if bus_state == "BUS-OFF" else "ok", "bus_state": bus_state}
    given["fault_code"] = fault_code
    assert says in hint(given)
