"""The page with cameras that are not the emulator's: two H.264 RTP streams (Debian's
ffmpeg, 640x480 at 20 frames/s, through their SDP files) read by the backend of a rig
without an emulator, decoded, encoded to JPEG and relayed. Each view keeps drawing new
frames (the rate they come at is a figure of `uw3hil bench --only sources`, not of a
test on a shared machine) and its frame age says that it counts from the frame's
arrival: these sources give no capture time."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from protocol.timing import wait_until
from rig.browser import chromium_executable, open_page
from rig.processes import RigOptions, make_tokens, running_rig
from tests.backend.vision.ffmpeg_sources import (
    ffmpeg_or_skip,
    free_rtp_port,
    h264_over_rtp,
    wait_for_sdp,
)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.processes,
    pytest.mark.skipif(
        chromium_executable() is None, reason="no Chromium (apt-get install chromium)"
    ),
]

SIDES = ("left", "right")
FIRST_FRAME_S = 30.0  # the rig's start, ffmpeg's, the first key frame; a loaded machine
NEW_FRAMES = 20  # a second of the source's frames, drawn after the first
NEW_FRAMES_S = 60.0  # however slowly a loaded machine draws them


def drawn(page: Any) -> dict[str, int]:
    return page.evaluate("() => ({...window.uw3hil.stats.frames})")


def sequences(page: Any) -> dict[str, int]:
    """The newest frame the backend has of each camera, as its state says."""
    cameras = page.evaluate("() => window.uw3hil.state.cameras")
    return {side: cameras[side]["sequence"] or 0 for side in SIDES}


def test_rtp_cameras_are_drawn_with_their_age_since_arrival(browser: Any, tmp_path: Path) -> None:
    ffmpeg_or_skip()
    senders, settings = [], {"UW3HIL_BACKEND__STREAMS__ENABLED": "true"}
    for side in SIDES:
        sdp = tmp_path / f"{side}.sdp"
        senders.append((sdp, h264_over_rtp(free_rtp_port(), sdp, tmp_path / f"{side}.log")))
        settings[f"UW3HIL_BACKEND__STREAMS__{side.upper()}"] = json.dumps(str(sdp))
    tokens = make_tokens(("op", "operator"))
    # No emulator: the views need only the backend and its cameras (and two shared cores
    # are better left to the decoding, here and in the browser, than to a plant model).
    options = RigOptions(
        emulator=False, backend=True, tokens=tokens, settings=settings, workdir=tmp_path / "rig"
    )
    try:
        with running_rig(options) as rig:
            # The cameras start once the rig is up (until then the backend retries), so
            # that ffmpeg, held up by the rig's start, does not send a backlog in a burst.
            for sdp, sender in senders:
                sender.start()
                wait_for_sdp(sdp)
            page = open_page(browser, rig.page_url("op"))
            try:
                got = wait_until(lambda: all(drawn(page).values()), FIRST_FRAME_S, 0.1)
                assert got, f"no frames drawn: {drawn(page)}; {rig.log_tail(10)}"
                before, read = drawn(page), sequences(page)
                more = wait_until(
                    lambda: all(drawn(page)[s] - before[s] >= NEW_FRAMES for s in SIDES),
                    NEW_FRAMES_S,
                    0.1,
                )
                video = page.evaluate("() => window.uw3hil.stats.video")
                assert more, (
                    f"drawn {drawn(page)} after {before}; the backend read "
                    f"{sequences(page)} after {read}; the page's video stats {video}"
                )
                for side in SIDES:
                    label = page.locator(f"#age-{side}")
                    # Shown where the caption has room (1600 px and up), else in its tooltip.
                    assert "since arrival" in label.text_content(), label.text_content()
                    assert "no capture time" in (label.get_attribute("title") or "")
                cameras = page.evaluate("() => window.uw3hil.state.cameras")
                assert all(cameras[s]["source_kind"] == "sdp" for s in SIDES), cameras
            finally:
                page.context.close()
    finally:
        for _, sender in senders:
            sender.stop()
