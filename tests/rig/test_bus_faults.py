"""The loopback bus failing on purpose: a client asks for error-passive or bus-off, every
client gets the error frames a SocketCAN socket would (whatever its filters), frames pass
while error-passive and are lost while bus-off, and the bus reports its recovery. The
frames are judged by linux/can/error.h's numbers, written out here."""

from __future__ import annotations

import time

import can
import pytest

from rig import bus_faults

from .conftest import url

CAN_ERR_CRTL, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x004, 0x040, 0x100
CRTL_TX_PASSIVE, CRTL_ACTIVE = 0x20, 0x40
FILTERED = [{"can_id": 0x180, "can_mask": 0x7FF, "extended": False}]  # one ID only
DATA = can.Message(arbitration_id=0x180, data=bytes(8), is_extended_id=False)
BUS_OFF_S = 2.0  # long beside the few ms the test takes to send into it
PASSIVE_S = 0.3


def heard(bus: can.BusABC, seconds: float) -> list[can.Message]:
    out, deadline = [], time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        if (msg := bus.recv(left)) is not None:
            out.append(msg)
    return out


def errors(messages: list[can.Message]) -> list[can.Message]:
    return [m for m in messages if m.is_error_frame]


def until_recovered(bus: can.BusABC, timeout: float = 10.0) -> list[can.Message]:
    """Every frame up to and with the one that says the bus is back (restarted, or back
    to error-active)."""
    out, deadline = [], time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is None:
            continue
        out.append(msg)
        crtl_active = msg.arbitration_id & CAN_ERR_CRTL and msg.data[1] == CRTL_ACTIVE
        if msg.is_error_frame and (msg.arbitration_id == CAN_ERR_RESTARTED or crtl_active):
            return out
    raise AssertionError(f"the bus did not come back: {out}")


def test_bus_off_sends_its_error_frames_to_all_and_loses_every_frame_till_restart(relay):
    channel = url(relay)
    with (
        can.Bus(interface="remote", channel=channel) as sender,
        can.Bus(interface="remote", channel=channel, can_filters=FILTERED) as node,
    ):
        answer = bus_faults.inject("bus-off", BUS_OFF_S, channel)
        assert answer == {"state": "bus-off", "duration_s": BUS_OFF_S}
        for _ in range(5):
            sender.send(DATA)  # lost: nothing reaches anyone while bus-off
        got = until_recovered(node)
        sender.send(DATA)
        later = heard(node, 0.3)
    assert [m.is_error_frame for m in got] == [True] * 4, got  # no data frame among them
    warning, passive, bus_off, restarted = got
    assert warning.arbitration_id & CAN_ERR_CRTL and warning.data[6] == 96
    assert passive.arbitration_id & CAN_ERR_CRTL and passive.data[1] == CRTL_TX_PASSIVE
    assert passive.data[6] == 128  # the tx error counter
    assert bus_off.arbitration_id == CAN_ERR_BUSOFF and len(bus_off.data) == 8
    assert restarted.arbitration_id == CAN_ERR_RESTARTED
    assert [m.arbitration_id for m in later] == [0x180]  # frames pass again
    assert relay.dropped_by_fault == 5


def test_error_passive_lets_frames_pass_with_bus_errors_then_comes_back_active(relay):
    channel = url(relay)
    with (
        can.Bus(interface="remote", channel=channel) as sender,
        can.Bus(interface="remote", channel=channel, can_filters=FILTERED) as node,
    ):
        bus_faults.inject("error-passive", PASSIVE_S, channel)
        sender.send(DATA)
        got = until_recovered(node)
    data = [m for m in got if not m.is_error_frame]
    assert [m.arbitration_id for m in data] == [0x180]  # frames still pass
    crtl = [m for m in errors(got) if m.arbitration_id & CAN_ERR_CRTL]
    assert crtl[1].data[1] == CRTL_TX_PASSIVE and crtl[-1].data[1] == CRTL_ACTIVE
    bus_errors = len(errors(got)) - len(crtl)
    # berr-reporting: a bus error every period while it lasts, on the relay's own clock
    assert bus_errors >= PASSIVE_S / bus_faults.BUS_ERROR_PERIOD_S - 1
    assert relay.dropped_by_fault == 0


@pytest.mark.parametrize(
    ("payload", "says"),
    [
        ({"state": "on-fire", "duration_s": 1}, "one of error-passive, bus-off"),
        ({"state": "bus-off", "duration_s": 0}, "duration_s 0"),
        ({"state": "bus-off", "duration_s": 3600}, "duration_s 3600"),
        ("bus-off", "a bus_fault payload is"),
    ],
)
def test_a_bad_request_is_refused_with_what_is_allowed(relay, payload, says):
    with can.Bus(interface="remote", channel=url(relay)) as bus:
        bus.remote_protocol.send(bus_faults.EVENT, payload)
        with pytest.raises(can.CanError, match=says):
            heard(bus, 1.0)


def test_a_clients_error_frame_reaches_nobody(relay):
    channel = url(relay)
    with (
        can.Bus(interface="remote", channel=channel) as liar,
        can.Bus(interface="remote", channel=channel) as node,
    ):
        liar.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8))
        assert heard(node, 0.3) == []


def test_a_client_without_the_token_cannot_fail_the_bus(relay):
    with pytest.raises(Exception):  # noqa: B017 - refused at the handshake, before any event
        bus_faults.inject("bus-off", 1.0, f"ws://127.0.0.1:{relay.server_port}/not-the-token0")
    assert relay.dropped_by_fault == 0
