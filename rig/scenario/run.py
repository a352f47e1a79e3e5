"""Running a scenario: a fresh rig (or an existing one), the task, and the JSON report.

A fresh rig is `uw3hil bus`, `uw3hil emulator` and `uw3hil backend` as separate processes
on the `remote` bus, on free loopback ports, with a fresh "system" token for the runner
only, in a temporary directory (their logs and the audit log land there, nothing in the
source tree), started by the rig's one launcher (rig/processes.py) as `uw3hil sim` starts
them, and stopped afterwards by pid. The run passes when its
outcome is the scenario's `expect`: "success" (the world saw the tool seized and the cable
gripped, and the arm is at rest) or "safe_failure" (not gripped, the arm at rest after a
Stop). Exit code 0 on a pass, 1 otherwise; 2 for a bad scenario.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

from backend.config import BackendConfig
from protocol.cameras import Cameras
from protocol.config import load_section

from ..processes import TOLERANT_SETTINGS, ApiToken, RigOptions, start_rig, stop_rig
from ..processes import RigError as LaunchError
from .model import OperatorPostures, Scenario, ScenarioError, emulator_config
from .operator import Operator, OperatorError
from .task import Harness, Task

REST_RAD_S = 0.005  # true joint speeds below this: the arm is at rest
Progress = Callable[[str], None]


class RigError(RuntimeError):
    """The fresh rig did not come up."""


@dataclass
class Rig:
    api_url: str
    harness_url: str
    token: str
    children: list[subprocess.Popen] = field(default_factory=list)
    workdir: Path | None = None
    startup_s: float = 0.0

    def log_tail(self, lines: int = 15) -> dict[str, list[str]]:
        """The last lines of each child's log."""
        if self.workdir is None:
            return {}
        return {
            path.stem: path.read_text(errors="replace").splitlines()[-lines:]
            for path in sorted(self.workdir.glob("*.log"))
        }


def rig_options(scenario: Scenario, token: ApiToken, workdir: Path) -> RigOptions:
    """The launcher's options for this scenario: the rig's tolerant setting (the task is
    not a timing test), then the scenario's own emulator overrides and start-up faults."""
    boot = [
        a
        for spec in scenario.fault_specs()
        if spec.kind == "boot-delay"  # start-up only: the emulator takes it at its start
        for a in ("--fault", f"boot-delay={spec.value:g}")
    ]
    return RigOptions(
        video=scenario.video,
        backend=True,
        emulator_args=tuple(boot),
        settings=TOLERANT_SETTINGS | scenario.emulator_env(),
        tokens={token.name: token},
        workdir=workdir,
    )


@contextlib.contextmanager
def fresh_rig(scenario: Scenario, progress: Progress, keep: bool = False) -> Iterator[Rig]:
    """The rig for this scenario, up and answering; stopped on exit unless ``keep``."""
    workdir = Path(tempfile.mkdtemp(prefix="uw3hil-run-"))
    token = ApiToken("runner", "system")
    progress(f"starting the rig in {workdir}: bus server, emulator, backend")
    try:
        started = start_rig(rig_options(scenario, token, workdir))
    except LaunchError as exc:
        raise RigError(f"the rig did not come up: {exc}") from None
    rig = Rig(started.api_url, started.harness_url, token.token, started.children, workdir)
    rig.startup_s = started.startup_s
    try:
        yield rig
    finally:
        if keep:
            pids = ", ".join(str(c.pid) for c in rig.children)
            progress(f"rig kept, pids {pids}: --api {rig.api_url} --harness {rig.harness_url}")
            progress(f"  --token {rig.token}")
        else:
            stop_rig(started)


def run_scenario(
    scenario: Scenario,
    progress: Progress,
    rig: Rig | None = None,
    config: str | None = None,
    keep_rig: bool = False,
) -> dict:
    """Run ``scenario`` on ``rig`` (an existing one) or on a fresh one; the report."""
    if rig is not None:
        if scenario.emulator or any(s.kind == "boot-delay" for s in scenario.fault_specs()):
            raise ScenarioError(
                f"scenario {scenario.name!r} changes the emulator's configuration or start-up, "
                "which only a fresh rig can apply: run it without --api/--harness/--token"
            )
        return _run_on(scenario, rig, progress, config)
    try:
        with fresh_rig(scenario, progress, keep=keep_rig) as started:
            report = _run_on(scenario, started, progress, config)
            report["rig"]["startup_s"] = started.startup_s
            if not report["passed"]:
                report["rig"]["log_tail"] = started.log_tail()
    except RigError as exc:
        progress(str(exc))
        failed = {"result": "failure", "passed": False, "reason": str(exc)}
        return _head(scenario) | failed | {"simulated": True}
    if report["passed"] and not keep_rig:
        shutil.rmtree(started.workdir, ignore_errors=True)
    return report


def _run_on(scenario: Scenario, rig: Rig, progress: Progress, config: str | None) -> dict:
    harness = Harness(rig.harness_url)
    deadline = time.monotonic() + scenario.timeout_s
    operator = Operator(rig.api_url, rig.token, scenario.jog_speed_fraction, deadline, progress)
    backend = load_section("backend", BackendConfig, config)
    cameras = load_section("cameras", Cameras, config)  # the images come from the true ones
    scene = emulator_config(scenario, config).scene
    postures = load_section("scripted_operator", OperatorPostures, config)
    task = Task(operator, harness, scenario, scene, backend, cameras, postures)
    harness.call("DELETE", "/faults")
    harness.call("POST", "/reset")  # the tool back in its bucket: every run starts the same
    events_from = len(harness.truth()["world"]["events"])
    steps, reason = None, None
    try:
        steps = task.run()
    except (OperatorError, httpx.HTTPError) as exc:
        reason = str(exc) or type(exc).__name__
        progress(f"the task failed: {reason}")
        with contextlib.suppress(OperatorError, httpx.HTTPError):
            operator.call("POST", "/stop")  # every role, every state: the safe way out
    task.close_trial(reason)
    return report(scenario, rig, operator, harness, task, steps, reason, events_from)


def report(
    scenario: Scenario,
    rig: Rig,
    operator: Operator,
    harness: Harness,
    task: Task,
    steps: dict[str, float] | None,
    reason: str | None,
    events_from: int,
) -> dict:
    """The run's JSON report, judged against the harness truth once the arm is at rest."""
    truth = harness.truth()
    end = time.monotonic() + 15.0
    while not _at_rest(truth) and time.monotonic() < end:
        time.sleep(0.2)
        truth = harness.truth()
    world = truth["world"]
    events = world.pop("events")[events_from:]
    kinds = [e["kind"] for e in events]
    at_rest = _at_rest(truth)
    if reason is None and not ("tool_seized" in kinds and world["seized"]):
        reason = "the world never saw the tool seized"
    if reason is None and not ("cable_gripped" in kinds and world["cable_gripped"]):
        reason = "the world never saw the cable gripped"
    if reason is None and not at_rest:
        reason = "the arm is not at rest at the end"
    contacts = world.get("contacts_begun", 0)
    if reason is None and contacts:
        began = [e["detail"]["bodies"] for e in events if e["kind"] == "contact_began"]
        touched = sorted({" and ".join(bodies) for bodies in began})
        reason = f"the arm touched what it must not, {contacts} times: {', '.join(touched)}"
    if reason is None:
        result = "success"
    else:
        result = "safe_failure" if at_rest and not world["cable_gripped"] else "failure"
    state: dict = {}
    with contextlib.suppress(OperatorError, httpx.HTTPError):
        state = operator.state()
    return {
        **_head(scenario),
        "result": result,
        "passed": result == scenario.expect,
        "reason": reason,
        "steps_s": steps,
        "total_s": None if steps is None else round(sum(steps.values()), 2),
        "contacts": contacts,
        "world_steps_s": _world_steps(events, task.started_wall),
        "events": events,
        "assist": task.gross_motions,
        "trial": task.trial,
        "final": {"truth": truth, "at_rest": at_rest},
        "errors": {"fault": state.get("fault"), "hint": state.get("hint")}
        | {"recoveries": operator.recoveries, "api_errors": operator.api_errors[-20:]},
        "rig": {"api": rig.api_url, "harness": rig.harness_url, "fresh": bool(rig.children)}
        | {"load_1min": round(os.getloadavg()[0], 1), "api_latency_ms": _latency(operator)},
        "simulated": True,
    }


def _latency(operator: Operator) -> dict:
    """The API's round trips as the operator saw them: a busy machine shows here."""
    samples = np.array(operator.latencies_s or [np.nan]) * 1000
    return {"requests": len(operator.latencies_s)} | {
        f"p{q}": round(float(np.percentile(samples, q)), 1) for q in (50, 95)
    }


def _head(scenario: Scenario) -> dict:
    return {"scenario": scenario.name, "mode": scenario.mode, "expect": scenario.expect}


def _at_rest(truth: dict) -> bool:
    return all(abs(v) < REST_RAD_S for v in truth["joint_speeds_rad_s"])


def _world_steps(events: list[dict], started_wall: float | None) -> dict[str, float] | None:
    """The same three steps from the world's own events (the fingers starting to move)."""
    if started_wall is None:
        return None
    times, wanted = [started_wall], ["jaw_opened", "jaw_closed", "tool_closed"]
    for event in events:
        if wanted and event["kind"] == wanted[0] and event["wall_time"] >= times[-1]:
            times.append(event["wall_time"])
            wanted.pop(0)
    names = ("approaching", "seizing", "displacing")
    return {n: round(b - a, 2) for n, a, b in zip(names, times, times[1:], strict=False)}
