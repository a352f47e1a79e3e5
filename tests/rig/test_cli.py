"""The `uw3hil` command's own behaviour: help, tables, and one clean line per error."""

from __future__ import annotations

import subprocess
import sys

import cantools
import pytest

from protocol import DBC_PATH, PACKAGE_DIR
from protocol.table import BEGIN, END, generated_section


def uw3hil(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=timeout
    )


def test_help_lists_every_subcommand():
    out = uw3hil("--help").stdout
    for command in ("sim", "bus", "emulator", "can", "bench"):
        assert command in out


def test_can_list_shows_every_frame_of_the_dbc():
    db = cantools.database.load_file(str(DBC_PATH))
    out = uw3hil("can", "list").stdout
    for message in db.messages:
        assert message.name in out
        assert f"0x{message.frame_id:03X}" in out


def test_protocol_readme_table_is_generated_from_the_current_dbc():
    readme = (PACKAGE_DIR / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index(BEGIN) : readme.index(END) + len(END)]
    assert section == generated_section(), "run: uw3hil can list --update-readme"


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("emulator", "--fault", "bogus"), "bad fault spec 'bogus'"),
        (("emulator", "--fault", "stuck=9"), "joint must be 1..6"),
        (("emulator", "-i", "remote", "-c", "ws://127.0.0.1:1/"), "interface 'remote', channel"),
        (("emulator", "-i", "nonsense"), "unknown CAN interface 'nonsense'"),
        (("can", "decode", "/nonexistent.log"), "No such file"),
    ],
)
def test_bad_input_gives_one_clean_error_line(args, expected):
    result = uw3hil(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert expected in lines[0]
    assert "Traceback" not in result.stderr


def test_bad_config_names_the_key(tmp_path):
    config = tmp_path / "rig.toml"
    config.write_text("[emulator]\nwatchdog_timeout_s = 5.0\n")
    result = uw3hil("emulator", "--config", str(config), "-i", "virtual")
    assert result.returncode == 2
    assert "emulator.watchdog_timeout_s" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_bad_initial_position_names_the_joint_and_limit(tmp_path):
    config = tmp_path / "rig.toml"
    config.write_text("[emulator]\ninitial_positions_deg = [0, 95, -60, 0, 0, 0]\n")
    result = uw3hil("emulator", "--config", str(config), "-i", "virtual")
    assert result.returncode == 2
    assert "joint 2 (shoulder_pitch)" in result.stderr and "-30.0, 90.0" in result.stderr


def test_debug_shows_the_traceback():
    result = uw3hil("--debug", "emulator", "--fault", "bogus")
    assert result.returncode != 0 and "Traceback" in result.stderr


@pytest.mark.parametrize(
    "args", [("nonsense",), ("emulator", "--seed", "x"), ("can",), ("bench", "--duration")]
)
def test_usage_errors_are_one_line_with_a_pointer_to_help(args):
    result = uw3hil(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--help" in lines[0], result.stderr


def test_a_scene_the_cameras_cannot_see_is_refused_at_start_up(tmp_path):
    config = tmp_path / "rig.toml"
    config.write_text(
        (PACKAGE_DIR / "rig.toml").read_text()
        + "\n[emulator.scene.cable]\npoints_m = [[1.3, 3.0, -1.58], [1.5, 3.2, -1.58]]\n"
    )
    result = uw3hil("emulator", "--config", str(config), "-i", "virtual", "--no-video")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "cable" in lines[0] and "camera" in lines[0], result.stderr


def test_the_task_bench_finds_the_shipped_scenarios() -> None:
    from rig.bench import task

    assert (task.SCENARIOS / "default-assisted.toml").is_file(), task.SCENARIOS
