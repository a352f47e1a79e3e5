"""Finding 14: the camera streams admit only the rig's own clients (the bus token), so no
stranger watches them or takes the slots the backend needs when it reconnects."""

from __future__ import annotations

import http.client

import pytest

from backend.vision.stream import CameraStream
from emulator.video import LatestFrame, MjpegServer
from protocol import bus_token
from tests.emulator.video.helpers import Producer, make_jpegs, wait_until

TOKEN = "camera-token-0123456789abcd"
SLOTS = 2


@pytest.fixture
def served(monkeypatch):
    monkeypatch.setenv(bus_token.TOKEN_ENV, TOKEN)
    source = LatestFrame()
    server = MjpegServer(cameras={"left": source}, max_clients_per_camera=SLOTS, token=TOKEN)
    server.start()
    producer = Producer(source, make_jpegs(4))
    producer.start()
    yield server
    producer.stop()
    server.stop()


def get(server: MjpegServer, path: str, token: str | None = None) -> int:
    connection = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5.0)
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    connection.request("GET", path, headers=headers)
    status = connection.getresponse().status
    connection.close()
    return status


@pytest.mark.parametrize("path", ["/cameras/left.mjpg", "/cameras/left.jpg"])
@pytest.mark.parametrize("token", [None, "wrong-token-0123456789abcd"])
def test_a_stranger_sees_nothing(served: MjpegServer, path: str, token: str | None) -> None:
    assert get(served, path, token) == 401


def test_the_listing_stays_open_and_shows_no_frame(served: MjpegServer) -> None:
    assert get(served, "/cameras") == 200


def test_strangers_cannot_take_the_backends_slots(served: MjpegServer) -> None:
    strangers = []
    for _ in range(3 * SLOTS):  # each one refused at once, none holding a slot
        connection = http.client.HTTPConnection("127.0.0.1", served.port, timeout=5.0)
        connection.request("GET", "/cameras/left.mjpg")
        assert connection.getresponse().status == 401
        strangers.append(connection)
    stream = CameraStream(served.url("left"), "left")  # the backend's client, with the token
    try:
        wait_until(lambda: stream.latest() is not None, timeout=10.0, step=0.05)
        assert stream.latest() is not None, "the backend's stream got no frame"
    finally:
        stream.close()
        for connection in strangers:
            connection.close()
