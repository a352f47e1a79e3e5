"""A closed loop in one process on a fake clock: the backend's manager cycle at its loop
rate against a real `EmulatorNode` at 1 kHz, joined by a python-can virtual bus. No
threads, no sleeps: every test is deterministic."""

from __future__ import annotations

import itertools

import can
import numpy as np
import pytest

from backend.app import Backend
from backend.config import BackendConfig
from emulator.config import EmulatorConfig
from emulator.node import EmulatorNode
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.messages import ControllerState
from tests.fakes import FakeClock

EMULATOR_PERIOD = 0.001
_channels = itertools.count()


class Loop:
    def __init__(self, backend_config: BackendConfig, emulator_config: EmulatorConfig) -> None:
        channel = f"loop-{next(_channels)}"
        self.emulator_bus = can.Bus(interface="virtual", channel=channel)
        self.backend_bus = can.Bus(interface="virtual", channel=channel)
        self.clock = FakeClock(500.0)
        self.node = EmulatorNode(
            self.emulator_bus, emulator_config, clock=self.clock, rng=np.random.default_rng(2)
        )
        cameras = load_section("cameras", Cameras)
        self.backend = Backend(self.backend_bus, backend_config, cameras, clock=self.clock)
        self.period = 1.0 / backend_config.loop_rate_hz
        self._next_backend = self.clock.now
        self.emulator_running = True

    def run(self, seconds: float, until=None) -> bool:
        """Advance both nodes; stop early (True) once ``until(loop)`` holds."""
        for _ in range(round(seconds / EMULATOR_PERIOD)):
            self.clock.now += EMULATOR_PERIOD
            if self.emulator_running:
                while (msg := self.emulator_bus.recv(0)) is not None:
                    self.node.inbox.append((msg, self.clock.now))
                self.node.cycle(self.clock.now, EMULATOR_PERIOD)
            if self.clock.now >= self._next_backend - 1e-9:
                self._next_backend += self.period
                self.backend.manager.cycle(self.clock.now, self.period)
            if until is not None and until(self):
                return True
        return False

    def enable(self) -> None:
        self.run(0.3)  # the controller boots
        self.backend.supervisor.enable()
        assert self.run(1.0, lambda lp: not lp.backend.supervisor.enable_pending)
        assert self.controller_state == ControllerState.ENABLED

    @property
    def controller_state(self) -> ControllerState:
        return self.node.controller.state

    @property
    def q_true(self) -> np.ndarray:
        return self.node.plant.q.copy()

    def close(self) -> None:
        self.emulator_bus.shutdown()
        self.backend_bus.shutdown()


@pytest.fixture
def make_loop():
    loops = []

    def make(backend=None, emulator=None) -> Loop:
        loop = Loop(backend or BackendConfig(), emulator or EmulatorConfig())
        loops.append(loop)
        return loop

    yield make
    for loop in loops:
        loop.close()


@pytest.fixture
def loop(make_loop) -> Loop:
    return make_loop()
