"""The same rig on SocketCAN `vcan0`, where the kernel has it."""

from __future__ import annotations

import can
import pytest

from protocol.bus import open_bus, socketcan_available
from protocol.can_errors import ERR_BUSOFF, ErrorState
from protocol.client import UW3Client
from protocol.messages import ControllerState, MotionCommand
from rig.processes import spawn, stop_all, wait_for_controller

pytestmark = [
    pytest.mark.processes,
    pytest.mark.vcan,
    pytest.mark.skipif(
        not socketcan_available("vcan0"),
        reason="no SocketCAN vcan0 interface on this machine (kernel without AF_CAN or no "
        "vcan0; create one with: ip link add dev vcan0 type vcan && ip link set up vcan0)",
    ),
]


def test_emulator_on_vcan0_enables_and_stops_by_itself():
    emulator = spawn("emulator", "-i", "socketcan", "-c", "vcan0", quiet=True)
    try:
        assert wait_for_controller("socketcan", "vcan0", timeout=10)
        client = UW3Client(open_bus("socketcan", "vcan0"))
        try:
            assert client.enable()
            for _ in range(20):
                client.command(MotionCommand((0.05, 0, 0, 0, 0, 0)))
                client.wait_for(lambda c: False, 0.01)
            assert client.wait_for_state(ControllerState.WATCHDOG, timeout=3.0)
        finally:
            client.bus.shutdown()
    finally:
        stop_all([emulator])


def test_an_error_frame_on_vcan0_is_the_bus_state_never_data():
    """vcan0 hands an error frame a socket sends to every socket with error reporting
    (python-can's socketcan turns it on), as a real interface hands the kernel's: the
    client takes it as the bus's state, and not as a frame of the protocol."""
    with open_bus("socketcan", "vcan0") as sender, UW3Client(open_bus("socketcan", "vcan0")) as c:
        sender.send(can.Message(arbitration_id=ERR_BUSOFF, is_error_frame=True, dlc=8))
        assert c.wait_for(lambda c: c.bus_health.state == ErrorState.BUS_OFF, timeout=2.0)
        assert c.bus_health.error_frames == 1
