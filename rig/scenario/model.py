"""Scenario files: one TOML file per scripted HIL run of the cable gripping task.

A scenario says which mode the scripted operator works in, how precisely it taps, how
fast it jogs, what the emulated world looks like (overrides of ``[emulator]``) and what
breaks on purpose (fault specs), and which outcome counts as a pass. Unknown fields and
wrong values are refused with the field named, before any process starts: a typo must
not silently turn a fault scenario into a plain one. The format: ``scenarios/README.md``.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from emulator.config import EmulatorConfig
from emulator.faults import FaultSpec
from protocol.config import (
    ENV_PREFIX,
    PerJoint,
    Section,
    describe_errors,
    load_section,
    per_joint,
    shipped,
)
from protocol.errors import ConfigError
from protocol.messages import N_JOINTS

KEY = re.compile(r"^[a-z][a-z0-9_]*(\.[a-z][a-z0-9_]*)*$")
TomlValue = str | bool | int | float | list | dict


class ScenarioError(ValueError):
    """A scenario file that cannot be run; the message names the file and the field."""


class OperatorPostures(Section):
    """Where the scripted operator parks the arm on the default scene (``[scripted_operator]``
    in rig.toml): these are the site's, like the scene's, not a scenario's."""

    ready_posture_deg: PerJoint = per_joint(
        "scripted_operator.ready_posture_deg", "before the approach to the handle, deg"
    )
    carry_posture_deg: PerJoint = per_joint(
        "scripted_operator.carry_posture_deg", "after the seize, before the approach to the cable"
    )
    ready_order: list[int] = Field(
        default_factory=shipped("scripted_operator.ready_order"),
        description="joints (1-based), one by one, to the ready posture and the handle's stand-off",
    )
    lift_order: list[int] = Field(
        default_factory=shipped("scripted_operator.lift_order"),
        description="joints (1-based), one by one, from the seize to the carry posture",
    )

    @field_validator("ready_order", "lift_order")
    @classmethod
    def _every_joint_once(cls, order: list[int]) -> list[int]:
        if sorted(order) != list(range(1, N_JOINTS + 1)):
            raise ValueError(f"must name each joint 1..{N_JOINTS} once, got {order}")
        return order


class Scenario(BaseModel):
    """One run of the cable gripping task by the scripted operator (paper Sec. 5)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1, max_length=80, description="what the report calls it")
    mode: Literal["assisted", "conventional"] = Field(
        description="assisted: taps, plan and go for the gross motions (paper Sec. 4); "
        "conventional: joint-by-joint tele-operation throughout"
    )
    seed: int = Field(1, ge=0, le=2**31, description="seed of the tap noise")
    tap_noise_px: float = Field(
        1.0, ge=0.0, le=20.0, description="standard deviation of each tap's error, px"
    )
    operator: str = Field("scripted", min_length=1, max_length=64, description="for the trial")
    set_index: int = Field(1, ge=1, le=1000, description="the trial's set number (paper: 1..6)")
    jog_speed_fraction: float = Field(
        0.8, gt=0.0, le=1.0, description="tele-operated joint speed, fraction of each limit"
    )
    timeout_s: float = Field(600.0, ge=10.0, le=7200.0, description="give up after, s")
    video: bool = Field(False, description="render the cameras and check taps on real frames")
    cable_point: int = Field(2, ge=0, le=199, description="cable polyline point to grip at")
    emulator: dict[str, TomlValue] = Field(
        default_factory=dict,
        description="overrides of [emulator] keys, dotted (scene.bucket.rpy_deg = [...])",
    )
    faults: list[str] = Field(
        default_factory=list,
        description="emulator fault specs KIND[=VALUE][@START][+DURATION], START from the "
        "task's start (boot-delay: from the emulator's start)",
    )
    expect: Literal["success", "safe_failure"] = Field(
        "success", description="the outcome that passes: the task done, or a safe stop"
    )

    @field_validator("emulator", mode="before")
    @classmethod
    def _flatten(cls, value: Any) -> Any:
        if not isinstance(value, Mapping):
            return value
        flat = flatten(value)
        for key in flat:
            if not KEY.match(key):
                raise ValueError(f"override key {key!r}: lower-case dotted [emulator] keys only")
        return flat

    @field_validator("faults")
    @classmethod
    def _faults(cls, value: list[str]) -> list[str]:
        for spec in value:
            FaultSpec.parse(spec)  # raises ValueError naming the spec and what is wrong
        return value

    def emulator_env(self) -> dict[str, str]:
        """The overrides as the rig's environment variables (UW3HIL_EMULATOR__A__B)."""
        return {
            f"{ENV_PREFIX}EMULATOR__{key.upper().replace('.', '__')}": toml_value(value)
            for key, value in self.emulator.items()
        }

    def fault_specs(self) -> list[FaultSpec]:
        return [FaultSpec.parse(spec) for spec in self.faults]


def flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested TOML tables as dotted keys: ``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat |= flatten(value, f"{dotted}.")
        else:
            flat[dotted] = value
    return flat


def toml_value(value: Any) -> str:
    """``value`` as a TOML value, the form the rig's env overrides are parsed in."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ScenarioError(f"non-finite number {value!r} in an [emulator] override")
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise ScenarioError(f"unsupported value {value!r} in an [emulator] override")


def load_scenario(path: str | Path, config: str | None = None) -> Scenario:
    """Read and check a scenario file; `ScenarioError` names the field on any problem.
    The emulator overrides are validated against the rig configuration (``config`` or
    the default), so a wrong key or value is refused here, not by a child process."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"scenario {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"scenario {path}: cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario {path}: not valid TOML: {exc}") from None
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        message = describe_errors("scenario", exc).removeprefix("invalid rig configuration: ")
        raise ScenarioError(f"invalid scenario {path}: {message}") from None
    try:
        emulator_config(scenario, config)
    except ConfigError as exc:
        message = str(exc).removeprefix("invalid rig configuration: ")
        raise ScenarioError(f"invalid scenario {path}: [emulator] overrides: {message}") from None
    return scenario


def emulator_config(scenario: Scenario, config: str | None = None) -> EmulatorConfig:
    """The emulator's configuration as the scenario's rig runs it (overrides applied)."""
    return load_section(
        "emulator", EmulatorConfig, config, environ=os.environ | scenario.emulator_env()
    )
