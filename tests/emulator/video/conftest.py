"""Fixtures: distinct real JPEGs, a producer thread, a running MjpegServer."""

from __future__ import annotations

import pytest

from emulator.video import LatestFrame, MjpegServer

from .helpers import Producer, make_jpegs


@pytest.fixture(scope="session")
def jpegs() -> list[bytes]:
    return make_jpegs(8)


@pytest.fixture
def source() -> LatestFrame:
    return LatestFrame()


@pytest.fixture
def server(source: LatestFrame):
    srv = MjpegServer(cameras={"left": source}, max_clients_per_camera=3).start()
    yield srv
    srv.stop()


@pytest.fixture
def producer(source: LatestFrame, jpegs: list[bytes]):
    made = Producer(source, jpegs)
    yield made
    made.stop()
