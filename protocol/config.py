"""The rig configuration: one TOML file, one pydantic model per section.

Every parameter of the rig that is not in the URDF or the DBC lives in one file
(default: `protocol/rig.toml`; another with ``--config`` or ``UW3HIL_CONFIG``). Each
package owns the model of its section and validates it at start-up. Any value can be
overridden from the environment: ``UW3HIL_<SECTION>__<KEY>[__<SUBKEY>]=<TOML value>``,
e.g. ``UW3HIL_EMULATOR__WATCHDOG_TIMEOUT_S=0.2``.
"""

from __future__ import annotations

import copy
import os
import tomllib
from collections.abc import Callable, Mapping
from functools import cache
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from . import DEFAULT_CONFIG_PATH
from .errors import ConfigError
from .messages import N_JOINTS

ENV_PREFIX = "UW3HIL_"
ENV_CONFIG_PATH = "UW3HIL_CONFIG"

Model = TypeVar("Model", bound=BaseModel)
PerJoint = list[float]


class Section(BaseModel):
    """Base of every section model: unknown keys are errors, not silently ignored."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def per_joint(key: str, description: str) -> Any:
    """A field of one float per joint (joint 1 .. N_JOINTS) whose default is the shipped
    rig.toml's value at the dotted ``key``: per-joint values are written once, there, so
    that a joint added to the URDF, the DBC and rig.toml needs no change in code."""
    return Field(
        default_factory=shipped(key),
        min_length=N_JOINTS,
        max_length=N_JOINTS,
        description=description,
    )


def shipped(key: str) -> Callable[[], Any]:
    """A default factory: the value at the dotted ``key`` of the shipped rig.toml."""

    def value() -> Any:
        node: Any = _shipped_config()
        for part in key.split("."):
            node = node[part]
        return copy.deepcopy(node)

    return value


@cache
def _shipped_config() -> dict:
    return tomllib.loads(DEFAULT_CONFIG_PATH.read_text(encoding="utf-8"))


def config_path(path: str | Path | None = None, environ: Mapping[str, str] | None = None) -> Path:
    environ = os.environ if environ is None else environ
    return Path(path or environ.get(ENV_CONFIG_PATH) or DEFAULT_CONFIG_PATH)


def read_config(path: str | Path | None = None, environ: Mapping[str, str] | None = None) -> dict:
    """The raw configuration: the TOML file with the environment's overrides applied."""
    environ = os.environ if environ is None else environ
    file = config_path(path, environ)
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"rig configuration {file} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"rig configuration {file} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"rig configuration {file}: {exc}") from None
    for key, text in environ.items():
        if key.startswith(ENV_PREFIX) and "__" in key:
            _override(data, key[len(ENV_PREFIX) :].lower().split("__"), _parse_value(text))
    _world_from_site(data)
    return data


def _world_from_site(data: dict) -> None:
    """The emulated world is built as ``[site]`` describes the site (`protocol.site`):
    every key ``[emulator.scene]`` leaves out is taken from there, table by table, so that
    one description serves the backend and the emulator, and a scene key given anyway
    models the site not being where the backend believes."""
    site = data.get("site")
    if not isinstance(site, dict) or not site:
        return
    emulator = data.setdefault("emulator", {})
    if isinstance(emulator, dict):
        scene = emulator.setdefault("scene", {})
        if isinstance(scene, dict):
            _fill(scene, site)


def _fill(into: dict, defaults: dict) -> None:
    for key, value in defaults.items():
        if key not in into:
            into[key] = copy.deepcopy(value)
        elif isinstance(into[key], dict) and isinstance(value, dict):
            _fill(into[key], value)


def load_section(
    name: str,
    model: type[Model],
    path: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
) -> Model:
    """Validate one section; every problem is reported with its dotted key."""
    data = read_config(path, environ).get(name, {})
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(describe_errors(name, exc)) from None


def describe_errors(section: str, exc: ValidationError) -> str:
    problems = []
    for error in exc.errors():
        key = ".".join(str(p) for p in (section, *error["loc"]))
        shown = "" if error["type"] == "missing" else f" (got {error.get('input')!r})"
        problems.append(f"{key}: {error['msg']}{shown}")
    return "invalid rig configuration: " + "; ".join(problems)


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _override(data: dict, keys: list[str], value: Any) -> None:
    for key in keys[:-1]:
        child = data.setdefault(key, {})
        if not isinstance(child, dict):
            raise ConfigError(f"cannot override {'.'.join(keys)}: {key} is not a table")
        data = child
    data[keys[-1]] = value
