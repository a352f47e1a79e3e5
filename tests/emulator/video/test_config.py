"""VideoConfig: defaults, bounds, unknown keys, loading from a rig file."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from emulator.video import VideoConfig
from protocol.config import load_section
from protocol.errors import ConfigError


def test_defaults() -> None:
    config = VideoConfig()
    assert (config.fps, config.jpeg_quality, config.host, config.port, config.enabled) == (
        20.0,
        80,
        "127.0.0.1",
        8090,
        True,
    )


@pytest.mark.parametrize(
    "field, value",
    [("fps", 0.5), ("fps", 61), ("jpeg_quality", 29), ("jpeg_quality", 101), ("port", 70000)],
)
def test_out_of_bounds_values_are_refused(field: str, value: float) -> None:
    with pytest.raises(ValidationError, match=field):
        VideoConfig(**{field: value})


def test_unknown_keys_are_errors() -> None:
    with pytest.raises(ValidationError, match="frame_rate"):
        VideoConfig(frame_rate=10)


def test_loads_from_a_rig_file_with_env_overrides(tmp_path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("version = 1\n[video]\nfps = 30.0\njpeg_quality = 90\n")
    config = load_section("video", VideoConfig, rig, {"UW3HIL_VIDEO__PORT": "0"})
    assert (config.fps, config.jpeg_quality, config.port) == (30.0, 90, 0)
    rig.write_text("version = 1\n[video]\nfps = 100\n")
    with pytest.raises(ConfigError, match=r"video\.fps"):
        load_section("video", VideoConfig, rig, {})
