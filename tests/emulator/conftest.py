"""A fake-clock harness around one `EmulatorNode`: deterministic, no sleeps, no threads."""

from __future__ import annotations

import numpy as np
import pytest

from emulator.config import EmulatorConfig
from emulator.node import EmulatorNode
from protocol.client import Transmitter, UW3Client
from protocol.messages import (
    ControllerState,
    ControlMode,
    ControlRequest,
    EStop,
    MotionCommand,
    Request,
)
from tests.fakes import FakeClock

INTERNAL_PERIOD = 0.001


class Harness:
    """Drives the node one cycle at a time; frames go in through `send`, come out on
    a client bus that decodes and E2E-checks them like any other receiver would."""

    def __init__(
        self, bus, client_bus, config: EmulatorConfig, clock_start: float = 1000.0
    ) -> None:
        self.clock = FakeClock(clock_start)
        self.node = EmulatorNode(bus, config, clock=self.clock, rng=np.random.default_rng(1))
        self.tx = Transmitter(client_bus)
        self.client = UW3Client(client_bus, clock=self.clock)
        self.last_command_at = self.clock.now

    # time
    def run(
        self, seconds: float, command: MotionCommand | None = None, command_period: float = 0.01
    ) -> None:
        """Advance time; with ``command``, send it every ``command_period`` as a backend does."""
        next_command = self.clock.now
        for _ in range(round(seconds / INTERNAL_PERIOD)):
            if command is not None and self.clock.now >= next_command - 1e-9:
                self.send(command)
                self.last_command_at = self.clock.now
                next_command += command_period
            self.clock.now += INTERNAL_PERIOD
            self.node.cycle(self.clock.now, INTERNAL_PERIOD)
        self.client.poll(0.0)

    # input
    def send(self, message) -> list:
        frames = self.tx.frames(message)
        for frame in frames:
            self.node.inbox.append((frame, self.clock.now))
        return frames

    def inject(self, frame) -> None:
        self.node.inbox.append((frame, self.clock.now))

    def request(self, request: Request, mode: ControlMode = ControlMode.VELOCITY) -> None:
        self.send(ControlRequest(request, mode))
        self.run(0.005)

    def estop(self) -> None:
        self.send(EStop())
        self.run(0.002)

    def enable(self) -> None:
        self.run(self.node.config.boot_time_s + 0.01)
        self.request(Request.ENABLE)
        assert self.state == ControllerState.ENABLED

    # observation (the plant's truth, and what the controller reported on the bus)
    @property
    def state(self) -> ControllerState:
        return self.node.controller.state

    @property
    def q(self) -> np.ndarray:
        return self.node.plant.q.copy()

    @property
    def v(self) -> np.ndarray:
        return self.node.plant.v.copy()


@pytest.fixture
def make_harness(virtual_pair):
    def make(clock_start: float = 1000.0, **overrides) -> Harness:
        """A harness whose monotonic clock reads ``clock_start`` (the machine's uptime)."""
        return Harness(*virtual_pair, EmulatorConfig(**overrides), clock_start=clock_start)

    return make


@pytest.fixture
def harness(make_harness) -> Harness:
    return make_harness()
