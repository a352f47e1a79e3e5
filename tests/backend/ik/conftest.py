"""Fixtures for the IK tests: the UW3 chain and a default solver, built once."""

import numpy as np
import pytest

from backend.ik import WdlsSolver
from backend.kinematics import ArmKinematics

Q_HOME = np.radians([0.0, 20.0, -60.0, 40.0, 0.0, 0.0])


@pytest.fixture(scope="session")
def kin():
    return ArmKinematics.from_urdf()


@pytest.fixture(scope="session")
def solver(kin):
    return WdlsSolver(kin)
