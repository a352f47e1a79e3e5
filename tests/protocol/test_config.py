"""The rig configuration loader, on the emulator's section (TOML files in tmp_path only)."""

import tomllib

import pytest

from backend.config import BackendConfig
from emulator.config import EmulatorConfig
from protocol import DEFAULT_CONFIG_PATH
from protocol.config import load_section, read_config
from protocol.errors import ConfigError
from protocol.messages import N_JOINTS
from rig.scenario.model import OperatorPostures

SECTION = "emulator"
WATCHDOG_KEY = "emulator.watchdog_timeout_s"
WATCHDOG_ENV = "UW3HIL_EMULATOR__WATCHDOG_TIMEOUT_S"
# Field defaults and bounds of EmulatorConfig (emulator/config.py).
WATCHDOG_DEFAULT_S = 0.1
WATCHDOG_MAX_S = 1.0
WATCHDOG_MIN_S = 0.02
NO_ENV = {}


@pytest.fixture
def write(tmp_path):
    def write(text, name="rig.toml"):
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return write


def load(path, environ=NO_ENV):
    return load_section(SECTION, EmulatorConfig, path, environ=environ)


def test_empty_section_gives_the_model_defaults(write):
    config = load(write("[emulator]\n"))
    assert config == EmulatorConfig()
    assert config.watchdog_timeout_s == WATCHDOG_DEFAULT_S
    # Per-joint values are the shipped file's, read here with tomllib as the oracle.
    shipped = tomllib.loads(DEFAULT_CONFIG_PATH.read_text(encoding="utf-8"))["emulator"]
    assert config.hydraulics.tau_s == shipped["hydraulics"]["tau_s"]
    assert config.initial_positions_deg == shipped["initial_positions_deg"]
    assert len(config.initial_positions_deg) == N_JOINTS


def test_per_joint_values_are_written_only_in_the_shipped_file():
    """No model restates a per-joint list: each default is the shipped rig.toml's."""
    shipped = tomllib.loads(DEFAULT_CONFIG_PATH.read_text(encoding="utf-8"))
    backend = BackendConfig()
    assert backend.position_gain == shipped["backend"]["position_gain"]
    assert backend.accel_limit_rad_s2 == shipped["backend"]["accel_limit_rad_s2"]
    postures = OperatorPostures()
    assert postures.ready_posture_deg == shipped["scripted_operator"]["ready_posture_deg"]
    assert postures.lift_order == shipped["scripted_operator"]["lift_order"]
    # A default is a copy: changing one model's list leaves the next model's alone.
    backend.position_gain[0] = -1.0
    assert BackendConfig().position_gain == shipped["backend"]["position_gain"]


def test_missing_section_gives_the_model_defaults(write):
    assert load(write('[backend]\nname = "x"\n')) == EmulatorConfig()


def test_values_are_read_from_the_file(write):
    path = write(
        "[emulator]\n"
        "watchdog_timeout_s = 0.25\n"
        "e2e_max_delta = 5\n"
        'faults = ["drop:UW3_Status"]\n'
        "[emulator.hydraulics]\n"
        "deadband = 0.05\n"
        "[emulator.resolver]\n"
        "seed = 7\n"
    )
    config = load(path)
    assert config.watchdog_timeout_s == 0.25
    assert config.e2e_max_delta == 5
    assert config.faults == ["drop:UW3_Status"]
    assert config.hydraulics.deadband == 0.05
    assert config.resolver.seed == 7
    # Untouched keys keep their defaults.
    assert config.feedback_rate_hz == EmulatorConfig().feedback_rate_hz


@pytest.mark.skipif(not DEFAULT_CONFIG_PATH.exists(), reason="protocol/rig.toml not written yet")
def test_the_shipped_rig_toml_is_valid():
    assert isinstance(load(DEFAULT_CONFIG_PATH), EmulatorConfig)


def test_environment_override(write):
    path = write("[emulator]\nwatchdog_timeout_s = 0.5\n")
    config = load(path, {WATCHDOG_ENV: "0.2"})
    assert config.watchdog_timeout_s == 0.2


def test_environment_override_of_nested_and_list_values(write):
    env = {
        "UW3HIL_EMULATOR__HYDRAULICS__DEADBAND": "0.1",
        "UW3HIL_EMULATOR__INITIAL_POSITIONS_DEG": "[1, 2, 3, 4, 5, 6]",
        "UW3HIL_EMULATOR__GRIPPER__JAW_INITIAL_OPENING_M": "0.05",
    }
    config = load(write(""), env)
    assert config.hydraulics.deadband == 0.1
    assert config.initial_positions_deg == [1, 2, 3, 4, 5, 6]
    assert config.gripper.jaw_initial_opening_m == 0.05


def test_unrelated_environment_is_ignored(write):
    env = {"WATCHDOG_TIMEOUT_S": "5", "UW3HIL_CONFIG": "/nonexistent.toml", "UW3HIL_X": "1"}
    assert load(write("[emulator]\n"), env) == EmulatorConfig()


def test_environ_argument_replaces_os_environ(write, monkeypatch):
    monkeypatch.setenv(WATCHDOG_ENV, "0.5")
    path = write("[emulator]\nwatchdog_timeout_s = 0.3\n")
    assert load(path, NO_ENV).watchdog_timeout_s == 0.3
    # Without environ= the process environment applies.
    assert load_section(SECTION, EmulatorConfig, path).watchdog_timeout_s == 0.5


def test_read_config_applies_overrides_to_the_raw_data(write):
    data = read_config(write("[emulator]\nboot_time_s = 1.5\n"), {WATCHDOG_ENV: "0.2"})
    assert data == {"emulator": {"boot_time_s": 1.5, "watchdog_timeout_s": 0.2}}


@pytest.mark.parametrize("value", [WATCHDOG_MAX_S * 2, WATCHDOG_MIN_S / 2, -1, '"fast"'])
def test_out_of_bounds_value_names_the_dotted_key(write, value):
    with pytest.raises(ConfigError) as info:
        load(write(f"[emulator]\nwatchdog_timeout_s = {value}\n"))
    assert WATCHDOG_KEY in str(info.value)


def test_out_of_bounds_environment_value_names_the_dotted_key(write):
    with pytest.raises(ConfigError) as info:
        load(write("[emulator]\n"), {WATCHDOG_ENV: str(WATCHDOG_MAX_S * 5)})
    assert WATCHDOG_KEY in str(info.value)


def test_bounds_are_inclusive(write):
    path = write(f"[emulator]\nwatchdog_timeout_s = {WATCHDOG_MAX_S}\n")
    assert load(path).watchdog_timeout_s == WATCHDOG_MAX_S


@pytest.mark.parametrize(
    ("toml", "key"),
    [
        ("[emulator.hydraulics]\ndeadband = 0.5\n", "emulator.hydraulics.deadband"),
        ("[emulator]\ninitial_positions_deg = [0, 1]\n", "emulator.initial_positions_deg"),
        ("[emulator.resolver]\nbits = 40\n", "emulator.resolver.bits"),
    ],
)
def test_nested_errors_name_the_dotted_key(write, toml, key):
    with pytest.raises(ConfigError) as info:
        load(write(toml))
    assert key in str(info.value)


def test_every_problem_is_reported(write):
    with pytest.raises(ConfigError) as info:
        load(write("[emulator]\nwatchdog_timeout_s = 9\nboot_time_s = -1\n"))
    assert WATCHDOG_KEY in str(info.value)
    assert "emulator.boot_time_s" in str(info.value)


@pytest.mark.parametrize(
    ("toml", "key"),
    [
        ("[emulator]\nwatchdog_timeout = 0.2\n", "emulator.watchdog_timeout"),
        ("[emulator.gripper]\njaw_speed = 0.1\n", "emulator.gripper.jaw_speed"),
    ],
)
def test_unknown_key_is_an_error_naming_it(write, toml, key):
    with pytest.raises(ConfigError) as info:
        load(write(toml))
    assert key in str(info.value)


def test_unknown_key_from_the_environment_is_an_error_naming_it(write):
    with pytest.raises(ConfigError) as info:
        load(write(""), {"UW3HIL_EMULATOR__NO_SUCH_KEY": "1"})
    assert "emulator.no_such_key" in str(info.value)


def test_override_below_a_scalar_is_an_error(write):
    with pytest.raises(ConfigError) as info:
        load(write("[emulator]\nwatchdog_timeout_s = 0.2\n"), {WATCHDOG_ENV + "__X": "1"})
    assert "emulator.watchdog_timeout_s.x" in str(info.value)


@pytest.mark.parametrize(
    "text",
    ["[emulator\n", "[emulator]\nwatchdog_timeout_s = \n", "[emulator]\nx = 1\nx = 2\n"],
    ids=["unclosed-table", "missing-value", "duplicate-key"],
)
def test_malformed_toml_names_the_file(write, text):
    path = write(text, name="broken-rig.toml")
    with pytest.raises(ConfigError) as info:
        load(path)
    assert str(path) in str(info.value)


def test_missing_file_is_an_error_naming_it(tmp_path):
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError) as info:
        load(path)
    assert str(path) in str(info.value)


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


@pytest.mark.parametrize("kind", ["not-utf8", "directory"])
def test_unreadable_file_is_a_config_error(tmp_path, kind):
    path = tmp_path / "rig.toml"
    if kind == "directory":
        path.mkdir()
    else:
        path.write_bytes(b'[emulator]\nfaults = ["\xff"]\n')
    with pytest.raises(ConfigError):
        load(path)
