"""Fixtures of the backend's tests: the UW3 chain, built once."""

import pytest

from backend.kinematics import ArmKinematics
from protocol.urdf import load_robot


@pytest.fixture(scope="session")
def robot():
    return load_robot()


@pytest.fixture(scope="session")
def kin(robot):
    return ArmKinematics.from_urdf(robot)
