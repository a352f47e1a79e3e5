"""Decoding SocketCAN error frames into the CAN controller's error state.

The frames are built independently of the code under test: a ``struct can_frame`` packed
byte for byte as linux/can/error.h and linux/can.h lay it out (the constants written out
here from the header), then taken apart by python-can's own SocketCAN code, as a real
socket's frame is."""

from __future__ import annotations

import errno
import struct

import can
import pytest
from can.interfaces.socketcan.socketcan import dissect_can_frame

from protocol.can_errors import BusHealth, ErrorState, decode_error_frame, interface_state
from protocol.client import UW3Client
from protocol.e2e import Verdict
from protocol.resilient_bus import ResilientBus

# linux/can.h and linux/can/error.h, as numbers.
CAN_ERR_FLAG = 0x20000000
CAN_EFF_FLAG = 0x80000000
CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_BUSOFF = 0x004, 0x008, 0x040
CAN_ERR_BUSERROR, CAN_ERR_RESTARTED, CAN_ERR_CNT = 0x080, 0x100, 0x200
CRTL_RX_WARNING, CRTL_TX_WARNING, CRTL_RX_PASSIVE = 0x04, 0x08, 0x10
CRTL_TX_PASSIVE, CRTL_ACTIVE, CRTL_RX_OVERFLOW = 0x20, 0x40, 0x01
PROT_BIT0, PROT_TX = 0x08, 0x80
CAN_FRAME = struct.Struct("=IB3x8s")  # can_id, can_dlc, pad + 2 reserved, data[8]


def kernel_frame(classes: int, data: bytes = b"") -> can.Message:
    """An error frame as the kernel writes it into a raw socket, read as python-can's
    socketcan interface reads it (the ERR flag off the ID, an 11-bit ID kept)."""
    raw = CAN_FRAME.pack(CAN_ERR_FLAG | classes, 8, data.ljust(8, b"\0"))
    can_id, dlc, _flags, payload = dissect_can_frame(raw)
    extended = bool(can_id & CAN_EFF_FLAG)
    return can.Message(
        arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
        is_extended_id=extended,
        is_error_frame=bool(can_id & CAN_ERR_FLAG),
        dlc=dlc,
        data=payload,
    )


def test_the_header_layout_survives_python_cans_own_dissection() -> None:
    msg = kernel_frame(CAN_ERR_CRTL | CAN_ERR_CNT, bytes([0, CRTL_TX_PASSIVE, 0, 0, 0, 0, 128, 5]))
    assert msg.is_error_frame and msg.arbitration_id == 0x204 and len(msg.data) == 8


@pytest.mark.parametrize(
    ("classes", "data", "state", "counters"),
    [
        # candump -e: "20000204 [8] 00 08 00 00 00 00 60 00" (tx-error-warning at 96)
        (CAN_ERR_CRTL | CAN_ERR_CNT, [0, CRTL_TX_WARNING, 0, 0, 0, 0, 96, 0], "WARNING", (96, 0)),
        (CAN_ERR_CRTL, [0, CRTL_RX_WARNING], "WARNING", None),
        (CAN_ERR_CRTL | CAN_ERR_CNT, [0, CRTL_TX_PASSIVE, 0, 0, 0, 0, 128, 3], "PASSIVE", (128, 3)),
        (CAN_ERR_CRTL, [0, CRTL_RX_PASSIVE | CRTL_TX_WARNING], "PASSIVE", None),
        (CAN_ERR_BUSOFF, [], "BUS_OFF", None),
        (CAN_ERR_RESTARTED, [], "ACTIVE", None),
        (CAN_ERR_CRTL | CAN_ERR_CNT, [0, CRTL_ACTIVE, 0, 0, 0, 0, 80, 0], "ACTIVE", (80, 0)),
        (CAN_ERR_PROT | CAN_ERR_BUSERROR, [0, 0, PROT_BIT0 | PROT_TX], None, None),
        (CAN_ERR_CRTL, [0, CRTL_RX_OVERFLOW], None, None),
    ],
    ids=[
        "tx-warning",
        "rx-warning",
        "tx-passive",
        "rx-passive",
        "bus-off",
        "restarted",
        "back-active",
        "bus-error",
        "rx-overflow",
    ],
)
def test_an_error_frame_names_its_state_and_counters(classes, data, state, counters) -> None:
    frame = decode_error_frame(kernel_frame(classes, bytes(data)))
    expected = (
        None
        if state is None
        else {
            "WARNING": ErrorState.ERROR_WARNING,
            "PASSIVE": ErrorState.ERROR_PASSIVE,
            "BUS_OFF": ErrorState.BUS_OFF,
            "ACTIVE": ErrorState.ERROR_ACTIVE,
        }[state]
    )
    assert frame.state == expected
    assert (frame.tx_errors, frame.rx_errors) == (counters or (None, None))
    assert frame.describe()


def test_a_bus_error_is_described_by_its_protocol_bits() -> None:
    frame = decode_error_frame(kernel_frame(CAN_ERR_PROT | CAN_ERR_BUSERROR, bytes([0, 0, 0x88])))
    assert "cannot send dominant" in frame.describe() and "bus error" in frame.describe()


def test_a_data_frame_is_not_an_error_frame() -> None:
    with pytest.raises(ValueError, match="not an error frame"):
        decode_error_frame(can.Message(arbitration_id=0x040, data=bytes(8)))


def test_health_follows_the_state_and_counts_each_worsening_once() -> None:
    health = BusHealth()
    cnt = CAN_ERR_CRTL | CAN_ERR_CNT
    states = []
    for classes, data in [
        (cnt, [0, CRTL_TX_WARNING, 0, 0, 0, 0, 96, 0]),
        (cnt, [0, CRTL_TX_PASSIVE, 0, 0, 0, 0, 128, 0]),
        (CAN_ERR_PROT | CAN_ERR_BUSERROR, [0, 0, PROT_BIT0]),  # berr-reporting: no state
        (CAN_ERR_BUSOFF, []),
        (CAN_ERR_RESTARTED, []),
    ]:
        health.on_error_frame(kernel_frame(classes, bytes(data)))
        states.append(health.state)
    assert states == [
        ErrorState.ERROR_WARNING,
        ErrorState.ERROR_PASSIVE,
        ErrorState.ERROR_PASSIVE,
        ErrorState.BUS_OFF,
        ErrorState.ERROR_ACTIVE,
    ]
    assert health.worsened == 2  # into passive, into bus-off
    assert health.report().error_frames == 5
    assert health.report().tx_errors is None  # restarted: the counters start again


def test_a_refused_send_is_bus_off_until_a_send_goes() -> None:
    health = BusHealth()
    assert health.on_send_error(can.CanOperationError("Failed to transmit", errno.ENOBUFS))
    assert health.state == ErrorState.BUS_OFF and "ENOBUFS" in health.report().detail
    assert not health.on_send_error(can.CanOperationError("something else", errno.EINVAL))
    health.on_sent()
    assert health.state == ErrorState.ERROR_ACTIVE and health.worsened == 1


@pytest.mark.parametrize(
    ("bus_state", "state"),
    [
        (can.BusState.ACTIVE, ErrorState.ERROR_ACTIVE),
        (can.BusState.PASSIVE, ErrorState.ERROR_PASSIVE),
        (can.BusState.ERROR, ErrorState.BUS_OFF),
    ],
)
def test_python_cans_bus_state_maps_onto_the_error_state(bus_state, state) -> None:
    assert interface_state(bus_state) == state
    health = BusHealth()
    health.on_interface_state(bus_state)
    assert health.state == state


def test_the_client_takes_error_frames_as_the_bus_state_never_as_data(virtual_pair) -> None:
    node, wire = virtual_pair
    client = UW3Client(node)
    wire.send(kernel_frame(CAN_ERR_BUSOFF))
    client.poll(1.0)
    assert client.bus_health.state == ErrorState.BUS_OFF
    assert client.latest == {} and client.rx_errors.get(Verdict.UNKNOWN_ID, 0) == 0


class RefusingBus(can.BusABC):
    """A SocketCAN bus whose controller is bus-off: every write fails with ENOBUFS."""

    def __init__(self) -> None:
        super().__init__(channel="refusing")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Failed to transmit: No buffer space available", 105)

    def _recv_internal(self, timeout: float | None):
        return None, True

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR


def test_a_resilient_bus_keeps_its_link_when_the_bus_refuses_frames() -> None:
    bus = ResilientBus(RefusingBus, "refusing")
    with pytest.raises(can.CanOperationError) as refused:
        bus.send(can.Message(arbitration_id=0x100, data=bytes(8)))
    assert refused.value.error_code == errno.ENOBUFS
    assert bus.up and bus.losses == 0
    assert bus.state == can.BusState.ERROR  # the interface's own word, passed on
    bus.shutdown()
