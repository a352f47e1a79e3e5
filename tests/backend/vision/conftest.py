"""Fixtures of the vision tests: the rig's default stereo pair."""

import pytest

from backend.vision import Camera
from protocol.cameras import DEFAULT_CAMERAS

from . import rendered


@pytest.fixture(scope="session")
def left() -> Camera:
    return Camera.from_calibration(DEFAULT_CAMERAS.left)


@pytest.fixture(scope="session")
def right() -> Camera:
    return Camera.from_calibration(DEFAULT_CAMERAS.right)


@pytest.fixture(params=["numpy", "gl"])
def backend(request) -> str:
    """Each of the emulator's renderers in turn (GL skipped where it cannot run)."""
    if request.param == "gl" and rendered.gl_missing():
        pytest.skip(f"GL renderer unavailable: {rendered.gl_missing()}")
    return request.param
