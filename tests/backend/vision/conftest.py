"""Fixtures of the vision tests: the rig's default stereo pair."""

import pytest

from backend.vision import Camera
from protocol.cameras import DEFAULT_CAMERAS


@pytest.fixture(scope="session")
def left() -> Camera:
    return Camera.from_calibration(DEFAULT_CAMERAS.left)


@pytest.fixture(scope="session")
def right() -> Camera:
    return Camera.from_calibration(DEFAULT_CAMERAS.right)
