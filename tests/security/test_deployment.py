"""Finding 15: the container deployment as shipped is hardened (read from the files; no
container engine runs in the test suite): least privilege, bounded resources and logs,
health checks that fail when the arm cannot be commanded, secrets for every credential,
and dependencies that install only by hash."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

DOCKER = Path(__file__).resolve().parents[2] / "docker"
COMPOSE_FILES = ["compose.yaml", "compose.vcan.yaml"]
PIN = re.compile(r"^([A-Za-z0-9_.-]+)==([^\s\\]+)", re.MULTILINE)


def services(name: str) -> dict:
    return yaml.safe_load((DOCKER / name).read_text())["services"]


@pytest.mark.parametrize("name", COMPOSE_FILES)
def test_every_service_runs_with_least_privilege_and_bounded_logs(name: str) -> None:
    for service, spec in services(name).items():
        assert spec["cap_drop"] == ["ALL"], service
        assert "no-new-privileges:true" in spec["security_opt"], service
        assert spec["read_only"] is True, service
        assert spec["mem_limit"] and spec["pids_limit"], service
        options = spec["logging"]["options"]
        assert options["max-size"] and options["max-file"], service


@pytest.mark.parametrize("name", COMPOSE_FILES)
def test_the_backend_is_unhealthy_while_it_cannot_command_the_arm(name: str) -> None:
    check = " ".join(services(name)["backend"]["healthcheck"]["test"])
    assert "/api/v1/health" in check  # 503 while the CAN link or the loop is down


@pytest.mark.parametrize("name", COMPOSE_FILES)
def test_every_credential_is_a_mounted_secret(name: str) -> None:
    for service, spec in services(name).items():
        assert "uw3hil_bus_token" in spec.get("secrets", []), service
        env = spec.get("environment", {})
        assert not any("TOKEN=" in f"{k}={v}" and "FILE" not in k for k, v in env.items())


def test_the_image_installs_dependencies_only_by_hash() -> None:
    dockerfile = (DOCKER / "Dockerfile").read_text()
    assert "--require-hashes" in dockerfile and "requirements.lock" in dockerfile
    assert "constraints.txt" not in dockerfile.split("RUN", 1)[1].split("\n")[0]
    assert re.search(r"^FROM \$\{PYTHON_IMAGE\}", dockerfile, re.MULTILINE)  # digest-pinnable


def test_the_lock_pins_every_constraint_with_a_hash() -> None:
    constraints = dict(PIN.findall((DOCKER / "constraints.txt").read_text()))
    lock = (DOCKER / "requirements.lock").read_text()
    locked = dict(PIN.findall(lock))
    assert locked == constraints
    for entry in re.split(r"\n(?=[A-Za-z0-9_.-]+==)", lock.split("\n", 5)[-1]):
        if PIN.match(entry):
            assert re.search(r"--hash=sha256:[0-9a-f]{64}", entry), entry.splitlines()[0]


def test_the_lock_names_every_runtime_dependency() -> None:
    """The image installs with --no-deps: a dependency of pyproject.toml that the lock
    leaves out is missing in the image (coal once was: the backend did not start)."""
    pyproject = tomllib.loads((DOCKER.parent / "pyproject.toml").read_text())
    wanted = {canonicalize_name(Requirement(r).name) for r in pyproject["project"]["dependencies"]}
    constraints = {
        canonicalize_name(n) for n, _ in PIN.findall((DOCKER / "constraints.txt").read_text())
    }
    assert wanted <= constraints, sorted(wanted - constraints)
