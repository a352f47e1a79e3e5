"""Fixtures for the IK tests: the UW3 chain and a default solver, built once."""

import numpy as np
import pytest

from backend.ik import WdlsSolver
from backend.kinematics import ArmKinematics
from emulator.config import EmulatorConfig

Q_HOME = np.radians(EmulatorConfig().initial_positions_deg)  # the emulator's boot posture


@pytest.fixture(scope="session")
def kin():
    return ArmKinematics.from_urdf()


@pytest.fixture(scope="session")
def solver(kin):
    return WdlsSolver(kin)
