"""Findings 16-17: the emulated controller takes only what protocol/README.md says it
takes. Only classic data frames with 11-bit IDs are commands (an extended, remote, FD or
error frame is counted and ignored), and a frame refused for its range changes nothing,
not even the sequence: the valid frame after it with the same counter is taken."""

from __future__ import annotations

import logging

import can
import pytest

from protocol.codec import Codec, data_id_of
from protocol.e2e import Verdict, protect
from protocol.messages import MotionCommand, ValveCommand

JOG = MotionCommand((0.1, 0, 0, 0, 0, 0), ValveCommand.STOP, ValveCommand.STOP)
STILL = MotionCommand((0, 0, 0, 0, 0, 0), ValveCommand.STOP, ValveCommand.STOP)
MOVING_RAD_S = 0.01


def genuine_a(harness) -> can.Message:
    """A valid UW3_JointVelCmd_A moving J1 (the next counter), not yet sent."""
    return next(f for f in harness.tx.frames(JOG) if f.arbitration_id == 0x100)


@pytest.mark.parametrize(
    "flags",
    [
        {"is_extended_id": True},
        {"is_remote_frame": True},
        {"is_fd": True},
        {"is_error_frame": True},
    ],
    ids=["extended", "remote", "fd", "error"],
)
def test_a_frame_that_is_not_a_classic_data_frame_is_never_a_command(harness, flags) -> None:
    harness.enable()
    harness.run(0.2, STILL)
    before = harness.node.receiver.counts[Verdict.UNKNOWN_ID]
    valid = genuine_a(harness)
    for _ in range(20):  # a steady stream of them, as a driver setting the IDE bit would send
        harness.inject(can.Message(arbitration_id=0x100, data=valid.data, **flags))
        harness.run(0.01)
    assert abs(harness.v[0]) < MOVING_RAD_S, harness.v
    assert harness.node.receiver.counts[Verdict.UNKNOWN_ID] - before == 20


def test_error_frames_are_logged_as_the_bus_state_and_move_nothing(harness, caplog) -> None:
    """What a SocketCAN socket delivers when the bus fails (linux/can/error.h: bus-off is
    class 0x040, restarted 0x100): said in the log once per change, never a command."""
    harness.enable()
    with caplog.at_level(logging.WARNING, logger="emulator.node"):
        for classes in (0x040, 0x040, 0x100):
            harness.inject(can.Message(arbitration_id=classes, is_error_frame=True, dlc=8))
            harness.run(0.01)
    said = [r.getMessage() for r in caplog.records if "CAN bus" in r.getMessage()]
    assert said == ["CAN bus BUS-OFF (bus-off)", "CAN bus ERROR-ACTIVE (restarted)"]
    assert harness.state.name == "ENABLED" and max(abs(harness.v)) == 0


def unchecked(codec: Codec, name: str, values: dict, counter: int) -> can.Message:
    """A frame of ``name`` with ``values`` packed whatever their range, a good CRC."""
    message = codec.message(name)
    data = message.encode({"CRC": 0, "AliveCounter": 0, **values}, strict=False)
    protected = protect(data, data_id_of(message), counter)
    return can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=protected)


def out_of_range(codec: Codec, counter: int) -> can.Message:
    """UW3_JointVelCmd_A with J1 at 1.0 rad/s (its range is +-0.2618)."""
    values = {"J1_VelCmd": 1.0, "J2_VelCmd": 0, "J3_VelCmd": 0}
    return unchecked(codec, "UW3_JointVelCmd_A", values, counter)


def test_a_frame_refused_for_its_range_does_not_use_up_its_counter(harness) -> None:
    harness.enable()
    harness.run(0.2, STILL)
    valid = genuine_a(harness)  # counter k
    counter = valid.data[1] & 0x0F
    errors = harness.node.range_errors
    harness.inject(out_of_range(harness.node.codec, counter))  # counter k, out of range
    harness.run(0.005)
    assert harness.node.range_errors == errors + 1
    repeated = harness.node.receiver.counts[Verdict.REPEATED]
    harness.inject(valid)  # counter k again, valid: taken, as if the other never came
    harness.run(0.005)
    assert harness.node.receiver.counts[Verdict.REPEATED] == repeated
    assert harness.node.controller._demand[0] == pytest.approx(0.1)


def test_a_control_request_refused_for_its_range_changes_nothing(harness) -> None:
    harness.run(harness.node.config.boot_time_s + 0.01)
    codec = harness.node.codec
    message = codec.message("UW3_ControlRequest")
    bad = message.encode({"CRC": 0, "AliveCounter": 0, "Request": 15, "Mode": 0}, strict=False)
    harness.inject(
        can.Message(
            arbitration_id=0x010, is_extended_id=False, data=protect(bad, data_id_of(message), 0)
        )
    )
    harness.run(0.005)
    good = codec.encode("UW3_ControlRequest", {"Request": 1, "Mode": 0}, 0)  # same counter
    harness.inject(good)
    harness.run(0.005)
    assert harness.state.name == "ENABLED", harness.state
