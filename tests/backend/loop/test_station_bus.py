"""The station's own CAN link on a real bus server (`uw3hil bus`, its own process): it
sends e-stops that every node receives, and the server copies no frame to it."""

from __future__ import annotations

import time
from collections.abc import Iterator

import can
import pytest

from backend.loop.station_bus import RECEIVE_NOTHING, StationBus
from protocol.bus import open_bus
from protocol.codec import Codec
from protocol.resilient_bus import BusDown
from rig.processes import free_port, spawn, stop_all, wait_for_bus

pytestmark = pytest.mark.processes

FRAMES = 50


@pytest.fixture(scope="module")
def channel() -> Iterator[str]:
    port = free_port()
    server = spawn("bus", "--port", str(port), quiet=True)
    channel = f"ws://127.0.0.1:{port}/"
    try:
        wait_for_bus("remote", channel, [server], timeout=30.0)
        yield channel
    finally:
        stop_all([server])


def received(bus: can.BusABC, seconds: float = 0.5) -> list[can.Message]:
    frames, deadline = [], time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        if (msg := bus.recv(left)) is not None:
            frames.append(msg)
    return frames


def test_the_server_copies_no_frame_to_the_station(channel: str) -> None:
    sender, listener = open_bus("remote", channel), open_bus("remote", channel)
    station = open_bus("remote", channel, can_filters=RECEIVE_NOTHING)
    try:
        for k in range(FRAMES):
            sender.send(
                can.Message(arbitration_id=0x200 + k % 4, data=bytes(8), is_extended_id=False)
            )
        assert len(received(listener)) == FRAMES  # the frames were on the bus
        assert received(station, 0.2) == []
    finally:
        for bus in (sender, listener, station):
            bus.shutdown()


def test_the_stations_estop_reaches_the_other_nodes(channel: str) -> None:
    listener = open_bus("remote", channel)
    station = StationBus(open_bus("remote", channel, can_filters=RECEIVE_NOTHING))
    try:
        station.estop()
        names = [Codec().name_of(m.arbitration_id) for m in received(listener)]
        assert names == ["UW3_EStop"]
    finally:
        station.close()
        listener.shutdown()


class BusOffBus(can.BusABC):
    """A SocketCAN interface whose controller is bus-off: writes fail with ENOBUFS."""

    def __init__(self) -> None:
        super().__init__(channel="bus-off")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Failed to transmit: No buffer space available", 105)

    def _recv_internal(self, timeout: float | None):
        return None, True


def test_an_estop_the_bus_refuses_is_a_link_down_for_the_station() -> None:
    """So the station answers with what happened (the controller's watchdog stops the
    arm), instead of an error of its own."""
    station = StationBus(BusOffBus())
    try:
        with pytest.raises(BusDown, match="ENOBUFS: bus-off or down"):
            station.estop()
    finally:
        station.close()
