"""The forms a camera source takes, and which one the backend reads: its own override,
else the rig's [cameras] source, else the emulator's stream."""

from __future__ import annotations

import pytest

from backend.app import load_cameras
from backend.config import BackendConfig, StreamsConfig
from protocol.camera_sources import EMULATOR_SOURCES, shown_source, source_kind
from protocol.cameras import DEFAULT_CAMERAS, Cameras
from protocol.config import ConfigError, load_section


@pytest.mark.parametrize(
    ("source", "kind"),
    [
        ("http://127.0.0.1:8090/cameras/left.mjpg", "mjpeg"),
        ("https://cam.example/video.cgi?resolution=640x480", "mjpeg"),
        ("rtsp://user:secret@192.0.2.10:554/stream1", "rtsp"),
        ("rtsps://192.0.2.10/stream1", "rtsp"),
        ("/srv/cameras/left.sdp", "sdp"),
        ("relative/left.SDP", "sdp"),
        ("/dev/video0", "v4l2"),
        ("/dev/v4l/by-id/usb-cam-video-index0", "v4l2"),
    ],
)
def test_each_form_has_its_kind(source: str, kind: str) -> None:
    assert source_kind(source) == kind


@pytest.mark.parametrize(
    "source", ["", " /dev/video0", "ftp://host/x", "rtsp:///path", "/dev/sda", "left.mp4"]
)
def test_other_forms_are_refused_naming_the_accepted_ones(source: str) -> None:
    with pytest.raises(ValueError, match="camera source"):
        source_kind(source)


def test_a_bad_source_in_the_file_names_its_key(write_config) -> None:
    path = write_config('[cameras.left]\nsource = "ftp://host/cam"\n')
    with pytest.raises(ConfigError, match=r"cameras\.left\.source"):
        load_section("cameras", Cameras, path, {})


def test_credentials_are_not_shown() -> None:
    assert shown_source("rtsp://user:secret@192.0.2.10:554/s") == "rtsp://192.0.2.10:554/s"
    assert shown_source("/dev/video0") == "/dev/video0"


def test_the_backends_override_wins_then_the_rigs_source_then_the_emulator() -> None:
    rig = DEFAULT_CAMERAS.model_copy(
        update={"left": DEFAULT_CAMERAS.left.model_copy(update={"source": "/dev/video2"})}
    )
    plain = StreamsConfig(enabled=True)
    assert plain.source("left", rig) == "/dev/video2"
    assert plain.source("right", rig) == EMULATOR_SOURCES["right"]
    assert plain.source("left") == EMULATOR_SOURCES["left"]  # no calibration at hand
    override = StreamsConfig(enabled=True, left="rtsp://192.0.2.10/s")
    assert override.source("left", rig) == "rtsp://192.0.2.10/s"
    with pytest.raises(ValueError, match="camera source"):
        StreamsConfig(left="left.avi")


def test_a_believed_calibration_keeps_the_rigs_sources(write_config) -> None:
    path = write_config('[cameras.left]\nsource = "/srv/left.sdp"\n' + _calibration("left"))
    believed = load_section("cameras", Cameras, path, {}).left.model_copy(update={"source": None})
    config = BackendConfig(cameras=Cameras(left=believed))
    cameras = load_cameras(config, str(path))
    assert cameras.left.source == "/srv/left.sdp"
    assert cameras.right.source == EMULATOR_SOURCES["right"]


def _calibration(side: str) -> str:
    c = getattr(DEFAULT_CAMERAS, side)
    return (
        "\n".join(
            f"{k} = {v}" for k, v in c.model_dump(exclude={"source", "orientation_xyzw"}).items()
        ).replace("'", '"')
        + "\n"
    )


@pytest.fixture
def write_config(tmp_path):
    def write(text: str):
        path = tmp_path / "rig.toml"
        path.write_text(text)
        return path

    return write
