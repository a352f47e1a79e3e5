"""Scenario files: the shipped ones load, and a bad one is refused naming the field, before
any process starts (`uw3hil run` exits 2 with one line)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from rig.scenario import Scenario, ScenarioError, load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
GOOD = 'name = "t"\nmode = "assisted"\n'


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("name", ["default-assisted", "default-conventional"])
def test_the_shipped_scenarios_load(name):
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    assert scenario.name == name
    assert scenario.mode == name.removeprefix("default-")
    assert scenario.expect == "success"
    assert not scenario.emulator and not scenario.faults  # the default scene, nothing broken


def test_defaults_fill_everything_but_name_and_mode(tmp_path):
    scenario = load_scenario(write(tmp_path, GOOD))
    assert scenario.expect == "success"
    assert 0.0 < scenario.jog_speed_fraction <= 1.0


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('name = "t"\n', "scenario.mode"),  # missing
        ('mode = "assisted"\n', "scenario.name"),  # missing
        ('name = "t"\nmode = "autonomous"\n', "scenario.mode"),  # not a mode
        (GOOD + "jog_speed_fraction = 1.5\n", "scenario.jog_speed_fraction"),
        (GOOD + "tap_noise_px = -1\n", "scenario.tap_noise_px"),
        (GOOD + 'expect = "maybe"\n', "scenario.expect"),
        (GOOD + "video = 3\n", "scenario.video"),
        (GOOD + "jog_speed = 0.5\n", "scenario.jog_speed"),  # a typo: extra fields refused
        (GOOD + 'faults = ["stuck=9"]\n', "scenario.faults"),  # joint 9 does not exist
        (GOOD + 'faults = ["wobble"]\n', "scenario.faults"),  # no such kind
        (GOOD + '[emulator]\n"Scene.Bucket" = 1\n', "scenario.emulator"),  # not a config key
    ],
)
def test_a_bad_field_is_refused_by_name(tmp_path, text, field):
    with pytest.raises(ScenarioError) as caught:
        load_scenario(write(tmp_path, text))
    message = str(caught.value)
    assert field in message, message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("watchdog_timeout_s = 5.0", "emulator.watchdog_timeout_s"),  # out of its bounds
        ("no_such_key = 1", "emulator.no_such_key"),  # not in [emulator]
        ("scene.bucket.rpy_deg = [0.0, 1.0]", "emulator.scene.bucket.rpy_deg"),  # 2 of 3
    ],
)
def test_emulator_overrides_are_checked_against_the_rig_configuration(tmp_path, override, key):
    with pytest.raises(ScenarioError, match=r"\[emulator\] overrides") as caught:
        load_scenario(write(tmp_path, f"{GOOD}[emulator]\n{override}\n"))
    assert key in str(caught.value)


def test_emulator_overrides_become_the_rigs_environment(tmp_path):
    scenario = load_scenario(
        write(
            tmp_path,
            GOOD + "[emulator]\nwatchdog_timeout_s = 0.2\n"
            "scene.bucket.rpy_deg = [0.0, -50.0, -20.0]\nvideo.enabled = false\n",
        )
    )
    env = scenario.emulator_env()
    assert env == {
        "UW3HIL_EMULATOR__WATCHDOG_TIMEOUT_S": "0.2",
        "UW3HIL_EMULATOR__SCENE__BUCKET__RPY_DEG": "[0.0, -50.0, -20.0]",
        "UW3HIL_EMULATOR__VIDEO__ENABLED": "false",
    }
    for text in env.values():  # each is the TOML value the rig's config parser reads back
        tomllib.loads(f"v = {text}")


@pytest.mark.parametrize(
    ("text", "what"),
    [("name = [\n", "not valid TOML"), (None, "no such file")],
)
def test_unreadable_files_are_refused(tmp_path, text, what):
    path = write(tmp_path, text) if text else tmp_path / "missing.toml"
    with pytest.raises(ScenarioError, match=what):
        load_scenario(path)


def test_fault_specs_parse():
    scenario = Scenario(name="f", mode="conventional", faults=["stuck=3@5+2", "silence@1"])
    assert [s.kind for s in scenario.fault_specs()] == ["stuck", "silence"]


def test_the_command_exits_2_with_one_line_naming_the_field(tmp_path):
    path = write(tmp_path, 'name = "t"\nmode = "assisted"\nspeed = 2\n')
    done = subprocess.run(
        [sys.executable, "-m", "rig", "run", str(path)],
        capture_output=True,
        text=True,
        timeout=600,  # a cold interpreter on a busy machine
    )
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if "error" in line]
    assert len(lines) == 1 and "scenario.speed" in lines[0], done.stderr
    assert done.stdout == ""
