"""The same rig on SocketCAN `vcan0`, where the kernel has it."""

from __future__ import annotations

import pytest

from protocol.bus import open_bus, socketcan_available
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
