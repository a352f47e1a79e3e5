"""The arm, the default scene of the emulated world with a few extra solids close to the
arm, and random postures within the joint limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from backend.collision import CollisionModel
from backend.ik.sampling import random_configuration
from backend.kinematics import ArmKinematics
from emulator.config import EmulatorConfig
from emulator.world.config import SceneConfig
from emulator.world.geometry import bucket_parts, rov_parts, seabed_part
from protocol.site import pose_matrix

Q_BOOT = np.radians(EmulatorConfig().initial_positions_deg)  # rig.toml [emulator]
JAW_TRAVEL_M = (0.0, 0.05)


@dataclass(frozen=True)
class Thing:
    """An obstacle as any caller may describe one: the four attributes, nothing else."""

    name: str
    shape: str
    size: tuple
    pose: np.ndarray


def thing(name, shape, size, position, rpy_deg=(0.0, 0.0, 0.0)) -> Thing:
    return Thing(name, shape, tuple(size), pose_matrix(list(position), list(rpy_deg)))


# In the arm's working space, so that random postures come within centimetres of them.
EXTRA = (
    thing("crate", "box", (0.3, 0.3, 0.3), (1.2, 0.45, -0.35), (0, 0, 20)),
    thing("beam", "box", (1.2, 0.08, 0.08), (1.0, -0.35, 0.35), (0, 10, 0)),
    thing("post", "box", (0.1, 0.1, 0.8), (0.7, 0.6, -0.6)),
    thing("pipe", "cylinder", (0.06, 1.0), (1.5, 0.0, -1.2), (90, 0, 0)),
)


def default_scene() -> list:
    scene = SceneConfig()
    return [*rov_parts(scene), *bucket_parts(scene.bucket), seabed_part(scene)]


def random_postures(kin: ArmKinematics, rng: np.random.Generator, count: int) -> np.ndarray:
    return np.array([random_configuration(kin, rng) for _ in range(count)])


@pytest.fixture(scope="session")
def scene():
    return [*default_scene(), *EXTRA]


@pytest.fixture
def model(robot, kin, scene):
    return CollisionModel(scene, robot=robot, kinematics=kin)
