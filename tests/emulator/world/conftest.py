"""Fixtures of the world tests: the default scene, scene variants, and a driver that steps a
`World` the way the emulator node does (the real `Actuator` models, block_at from the world)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emulator.gripper import Actuator
from emulator.world.config import SceneConfig
from emulator.world.world import World
from protocol.messages import ValveCommand
from protocol.urdf import load_robot

WORLD_PERIOD_S = 0.01  # the node steps the world at ~100 Hz
INTERNAL_PERIOD_S = 0.001  # and its actuators at 1 kHz
JAW_MAX_M = 0.1
JAW_SPEED_M_S = 0.05  # emulator defaults ([emulator.gripper])
TOOL_STROKE_S = 2.0


@pytest.fixture(scope="session")
def scene() -> SceneConfig:
    return SceneConfig()


@pytest.fixture(scope="session")
def robot():
    return load_robot()


@pytest.fixture
def world(scene, robot) -> World:
    return World(scene, robot)


def scene_with(changes: dict[str, object]) -> SceneConfig:
    """The default scene with dotted keys replaced, e.g. {"bucket.position_m": [...]}."""
    data = copy.deepcopy(SceneConfig().model_dump())
    for dotted, value in changes.items():
        *path, last = dotted.split(".")
        node = data
        for key in path:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[int(last) if isinstance(node, list) else last] = value
    return SceneConfig.model_validate(data)


def moved(pose: np.ndarray, local_offset_m=(0.0, 0.0, 0.0), rotvec_deg=(0.0, 0.0, 0.0)):
    """``pose`` shifted by an offset and turned by a rotation vector, both in its own axes."""
    out = np.array(pose, dtype=float)
    out[:3, 3] = pose[:3, 3] + pose[:3, :3] @ np.asarray(local_offset_m, float)
    turn = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    out[:3, :3] = pose[:3, :3] @ turn
    return out


class Driver:
    """Steps a World like EmulatorNode: jaw and tool actuators at 1 kHz with block_at from
    the world, the world at 100 Hz with the TCP frame (the only link the world reads)."""

    def __init__(self, world: World, jaw_opening_m: float = 0.0, tool_opening: float = 1.0):
        self.world = world
        self.time_s = 0.0
        self.jaw = Actuator(jaw_opening_m, JAW_MAX_M, JAW_SPEED_M_S)
        self.tool = Actuator(tool_opening, 1.0, 1.0 / TOOL_STROKE_S)

    def run(
        self,
        seconds: float,
        tcp: np.ndarray,
        jaw: ValveCommand = ValveCommand.STOP,
        tool: ValveCommand = ValveCommand.STOP,
    ) -> None:
        self.jaw.command, self.tool.command = jaw, tool
        steps = round(WORLD_PERIOD_S / INTERNAL_PERIOD_S)
        for _ in range(math.ceil(seconds / WORLD_PERIOD_S - 1e-9)):
            self.jaw.block_at = self.world.jaw_block_at()
            self.tool.block_at = self.world.tool_block_at()
            for _ in range(steps):
                self.jaw.step(INTERNAL_PERIOD_S)
                self.tool.step(INTERNAL_PERIOD_S)
            self.time_s = round(self.time_s + WORLD_PERIOD_S, 9)
            self.world.step(
                self.time_s,
                {"tcp": tcp},
                self.jaw.opening,
                jaw == ValveCommand.CLOSE,
                self.tool.opening,
                tool == ValveCommand.CLOSE,
            )

    def seize(self, tcp: np.ndarray, open_to_m: float = 0.08) -> None:
        """Open the jaw to ``open_to_m`` at ``tcp``, then close it for long enough to shut."""
        self.run(open_to_m / JAW_SPEED_M_S, tcp, jaw=ValveCommand.OPEN)
        self.run(open_to_m / JAW_SPEED_M_S + 0.1, tcp, jaw=ValveCommand.CLOSE)


@pytest.fixture
def driver(world) -> Driver:
    return Driver(world)
