"""The DBC and the code say the same thing: every value table has its IntEnum with the
same names for the same values, and the emulator's frame rates are the DBC's cycle times
unless set. A table changed in the DBC alone (or an enum in the code alone) fails here."""

from __future__ import annotations

import enum

import pytest

from protocol import messages
from protocol.codec import load_database

ENUM_OF_SIGNAL = {
    ("UW3_EStop", "Source"): messages.EStopSource,
    ("UW3_ControlRequest", "Request"): messages.Request,
    ("UW3_ControlRequest", "Mode"): messages.ControlMode,
    ("UW3_JointVelCmd_B", "JawCmd"): messages.ValveCommand,
    ("UW3_JointVelCmd_B", "ToolCmd"): messages.ValveCommand,
    ("UW3_Status", "State"): messages.ControllerState,
    ("UW3_Status", "Mode"): messages.ControlMode,
    ("UW3_Status", "RequestResult"): messages.RequestResult,
    ("UW3_Status", "LastRequest"): messages.Request,
    ("UW3_Status", "FaultCode"): messages.FaultCode,
    ("UW3_GripperState", "JawState"): messages.ActuatorState,
    ("UW3_GripperState", "ToolState"): messages.ActuatorState,
    ("UW3_Heartbeat", "State"): messages.ControllerState,
}


def tables() -> dict[tuple[str, str], dict[str, int]]:
    return {
        (m.name, s.name): {str(name): int(value) for value, name in s.choices.items()}
        for m in load_database().messages
        for s in m.signals
        if s.choices
    }


def test_every_value_table_of_the_dbc_has_an_enum() -> None:
    assert set(tables()) == set(ENUM_OF_SIGNAL)


@pytest.mark.parametrize(("where", "kind"), ENUM_OF_SIGNAL.items(), ids=lambda v: str(v))
def test_the_enum_has_the_tables_names_and_values(where, kind: type[enum.IntEnum]) -> None:
    assert {member.name: member.value for member in kind} == tables()[where]


def test_every_value_table_enum_of_the_module_is_checked() -> None:
    declared = {
        value
        for value in vars(messages).values()
        if isinstance(value, type)
        and issubclass(value, enum.IntEnum)
        and value.__module__ == messages.__name__
    }
    assert declared == set(ENUM_OF_SIGNAL.values())


def test_the_emulators_frame_rates_default_to_the_dbcs_cycle_times() -> None:
    from emulator.config import EmulatorConfig

    db = load_database()
    config = EmulatorConfig()
    feedback_ms = db.get_message_by_name("UW3_JointPos_A").cycle_time
    slow_ms = db.get_message_by_name("UW3_Heartbeat").cycle_time
    assert config.feedback_rate_hz == 1000.0 / feedback_ms
    assert config.slow_rate_hz == 1000.0 / slow_ms
