"""The backend's loop when its CAN controller goes error-passive or bus-off: the fault is
latched and named, the arm stops (in bus-off by the controller's own watchdog, since no
frame goes), and nothing resumes until Enable, which is refused while the bus is off.
One process, a fake clock; error frames put on the wire as SocketCAN delivers them."""

from __future__ import annotations

from errno import ENOBUFS

import can
import numpy as np
import pytest

from backend.control.faults import FaultCode
from backend.errors import BusFault
from protocol.can_errors import ERR_BUSOFF, ERR_CNT, ERR_CRTL, ERR_RESTARTED, ErrorState
from protocol.messages import ControllerState, ControlMode

J1 = (0.1, 0.0, 0.0, 0.0, 0.0, 0.0)
STILL_RAD_S = 1e-6
TX_PASSIVE = 0x20


def error_frame(classes: int, data: bytes = b"") -> can.Message:
    return can.Message(
        arbitration_id=classes, is_error_frame=True, dlc=8, data=data.ljust(8, b"\0")
    )


class Severed:
    """Nothing passes between the two nodes (a bus-off controller takes no part in the
    bus), but the error frames still reach the backend, as its own socket gives them."""

    def __init__(self, loop) -> None:
        self.loop, self.on = loop, False
        self._send = loop.emulator_bus.send
        self._recv = loop.emulator_bus.recv
        loop.emulator_bus.send = self.send
        loop.emulator_bus.recv = self.recv

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.on:
            self._send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        while (msg := self._recv(0)) is not None:
            if not self.on:
                return msg
        return None


@pytest.fixture
def wire(loop):
    channel = loop.emulator_bus.channel_info.removeprefix("Virtual bus channel ")
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def jog(loop, seconds: float) -> None:
    for _ in range(round(seconds / 0.05)):
        loop.backend.teleop(J1)
        loop.run(0.05)


def test_bus_off_stops_the_arm_refuses_enable_and_waits_for_it_after_restart(loop, wire):
    cut = Severed(loop)
    loop.enable()
    jog(loop, 0.5)
    assert abs(loop.node.plant.v[0]) > 0.05
    cut.on = True
    wire.send(error_frame(ERR_BUSOFF))
    loop.run(0.02)  # read at the next cycle
    jog_refused = 0
    for _ in range(20):  # the operator keeps pushing the jog
        try:
            loop.backend.teleop(J1)
        except Exception:
            jog_refused += 1
        loop.run(0.05)
    backend = loop.backend
    assert backend.fault.code == FaultCode.BUS_OFF, backend.fault
    assert "bus-off" in backend.fault.text and "watchdog" in backend.fault.text
    assert backend.state.bus.state == ErrorState.BUS_OFF and backend.state.bus.error_frames == 1
    assert jog_refused == 20
    # The controller heard nothing: its watchdog stopped the arm.
    assert loop.controller_state == ControllerState.WATCHDOG
    assert np.all(np.abs(loop.node.plant.v) < STILL_RAD_S)
    with pytest.raises(BusFault, match="BUS-OFF"):
        backend.enable()
    assert backend.fault.code == FaultCode.BUS_OFF  # the refusal changed nothing
    # The bus comes back: nothing moves until Enable.
    cut.on = False
    wire.send(error_frame(ERR_RESTARTED))
    loop.run(1.0)
    assert backend.state.bus.state == ErrorState.ERROR_ACTIVE
    assert backend.fault is not None
    assert loop.controller_state == ControllerState.WATCHDOG
    assert np.all(np.abs(loop.node.plant.v) < STILL_RAD_S)
    loop.enable()
    assert backend.fault is None
    jog(loop, 0.5)
    assert abs(loop.node.plant.v[0]) > 0.05


def test_error_passive_stops_the_arm_on_the_controllers_ramp_and_enable_resumes(loop, wire):
    loop.enable()
    jog(loop, 0.5)
    passive = bytes([0, TX_PASSIVE, 0, 0, 0, 0, 130, 0])
    wire.send(error_frame(ERR_CRTL | ERR_CNT, passive))
    loop.run(0.02)
    for _ in range(20):
        with pytest.raises(Exception, match="error-passive"):
            loop.backend.teleop(J1)
        loop.run(0.05)
    backend = loop.backend
    assert backend.fault.code == FaultCode.BUS_ERROR_PASSIVE
    assert "tx errors 130" in backend.fault.text
    # Frames still pass: the controller was asked to hold, and did, still enabled.
    assert loop.controller_state == ControllerState.ENABLED
    assert loop.node.controller.mode == ControlMode.HOLD
    assert np.all(np.abs(loop.node.plant.v) < STILL_RAD_S)
    # Enable is the operator's decision on a bus that still passes frames.
    loop.enable()
    assert backend.fault is None and backend.state.bus.state == ErrorState.ERROR_PASSIVE
    loop.run(0.5)
    assert backend.fault is None  # still passive, not worse: not latched again
    wire.send(error_frame(0x0))  # an unspecified error frame: counted, no state
    wire.send(error_frame(ERR_BUSOFF))
    loop.run(0.1)
    assert backend.fault.code == FaultCode.BUS_OFF
    assert backend.state.bus.error_frames == 3


def test_bus_off_after_error_passive_is_what_the_fault_says(loop, wire):
    loop.enable()
    wire.send(error_frame(ERR_CRTL, bytes([0, TX_PASSIVE])))
    loop.run(0.05)
    assert loop.backend.fault.code == FaultCode.BUS_ERROR_PASSIVE
    wire.send(error_frame(ERR_BUSOFF))
    loop.run(0.05)
    assert loop.backend.fault.code == FaultCode.BUS_OFF


def test_the_interfaces_own_state_is_read_each_cycle(loop, monkeypatch):
    """python-can's `bus.state` where an interface has one (PCAN, IXXAT ...): ERROR is
    bus-off, back to ACTIVE the bus is back, and the fault stays until Enable."""
    loop.enable()
    said = {"state": can.BusState.ERROR}
    monkeypatch.setattr(type(loop.backend_bus), "state", property(lambda bus: said["state"]))
    loop.run(0.05)
    assert loop.backend.fault.code == FaultCode.BUS_OFF
    assert loop.backend.state.bus.error_frames == 0  # the interface said it, not a frame
    said["state"] = can.BusState.ACTIVE
    loop.run(0.05)
    assert loop.backend.state.bus.state == ErrorState.ERROR_ACTIVE
    assert loop.backend.fault.code == FaultCode.BUS_OFF


def test_sends_refused_with_enobufs_are_bus_off_not_an_error_of_the_cycle(loop):
    """A real bus-off on SocketCAN without restart-ms: every write fails with ENOBUFS
    (the transmit queue full). Nothing goes, so the controller's watchdog stops the arm;
    the cycle goes on and says why; once a send goes again the bus is back."""
    loop.enable()
    jog(loop, 0.5)
    send = loop.backend_bus.send

    def refused(msg, timeout=None):
        raise can.CanOperationError("Failed to transmit: No buffer space available", ENOBUFS)

    loop.backend_bus.send = refused
    loop.run(0.5)
    backend = loop.backend
    assert backend.fault.code == FaultCode.BUS_OFF and "ENOBUFS" in backend.fault.text
    assert backend.state.bus.state == ErrorState.BUS_OFF
    assert loop.controller_state == ControllerState.WATCHDOG
    assert np.all(np.abs(loop.node.plant.v) < STILL_RAD_S)
    with pytest.raises(BusFault):
        backend.enable()
    loop.backend_bus.send = send
    loop.run(0.1)
    assert backend.state.bus.state == ErrorState.ERROR_ACTIVE
    assert np.all(np.abs(loop.node.plant.v) < STILL_RAD_S)
    loop.enable()
    assert backend.fault is None
