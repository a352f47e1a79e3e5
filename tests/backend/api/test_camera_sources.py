"""The backend reading RTP cameras (H.264 through SDP files, served by Debian's ffmpeg):
its state says what the page shows (status, where the capture time came from, the
source's kind); a camera that goes away is reported there, and taps are refused until
its view is live again."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.config import StreamsConfig
from tests.backend.vision.ffmpeg_sources import (
    SIZE,
    FFmpeg,
    ffmpeg_or_skip,
    free_rtp_port,
    h264_over_rtp,
    wait_for_sdp,
)

from .conftest import Api, Rig, assert_problem, backend_config, start_rig, taps_of, wait_for

SIDES = ("left", "right")
LIVE_TIMEOUT_S = 30.0  # ffmpeg's start and the first key frame, on a loaded machine


@pytest.fixture(scope="module")
def senders(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[Path, FFmpeg]]]:
    ffmpeg_or_skip()
    where = tmp_path_factory.mktemp("rtp")
    senders = {}
    try:
        for side in SIDES:
            sdp = where / f"{side}.sdp"
            senders[side] = (sdp, h264_over_rtp(free_rtp_port(), sdp, where / f"{side}.log"))
            senders[side][1].start()
            wait_for_sdp(sdp)
        yield senders
    finally:
        for _, sender in senders.values():
            sender.stop()


@pytest.fixture(scope="module")
def rig(senders: dict[str, tuple[Path, FFmpeg]]) -> Iterator[Rig]:
    """This module's rig reads the two RTP streams (overrides conftest's `rig`)."""
    left, right = (str(senders[side][0]) for side in SIDES)
    config = StreamsConfig(enabled=True, left=left, right=right, stall_timeout_s=1.0)
    rig = start_rig(backend_config(streams=config))
    try:
        yield rig
    finally:
        rig.close()


def live(state: dict, *sides: str) -> bool:
    return all(state["cameras"][side]["status"] == "live" for side in sides or SIDES)


def test_rtp_cameras_are_live_stamped_on_receipt_and_a_lost_one_refuses_taps(
    api: Api, senders: dict[str, tuple[Path, FFmpeg]]
) -> None:
    state = api.wait_state(live, LIVE_TIMEOUT_S)
    for side in SIDES:
        camera = state["cameras"][side]
        assert camera["time_source"] == "receipt" and camera["source_kind"] == "sdp", camera
        frame = api.get(f"/cameras/{side}/frame.jpg", "viewer")
        assert frame.status_code == 200
        image = cv2.imdecode(np.frombuffer(frame.content, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (SIZE[1], SIZE[0], 3)
    api.take_control("op")
    assert api.post("/targets", json=taps_of(api.rig)).status_code == 200  # both live

    stream = api.rig.backend.streams["left"]
    retries_before = stream.reconnects
    senders["left"][1].stop()  # the left camera goes away
    # Judged once the reader has given up on the old socket and retried: before
    # that, a starved reader can still decode packets ffmpeg sent before it stopped,
    # and a camera seen stalled for a moment may rightly be live again.
    assert wait_for(lambda: stream.reconnects > retries_before, LIVE_TIMEOUT_S), "never retried"
    state = api.wait_state(lambda s: not live(s, "left"), LIVE_TIMEOUT_S)
    assert state["cameras"]["left"]["status"] in ("stalled", "reconnecting"), state["cameras"]
    refused = assert_problem(api.post("/targets", json=taps_of(api.rig)), 409, "stale_view")
    assert "camera left" in refused["detail"] and "live" in refused["detail"], refused
    assert api.get("/targets/current", "viewer").status_code == 200  # the last one stays

    senders["left"][1].start()  # back on the same port: read again
    api.wait_state(live, 2 * LIVE_TIMEOUT_S)
    assert api.post("/targets", json=taps_of(api.rig)).status_code == 200
