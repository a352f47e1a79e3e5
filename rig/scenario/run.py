"""Running a scenario: a fresh rig (or an existing one), the task, and the JSON report.

A fresh rig is `uw3hil bus`, `uw3hil emulator` and `uw3hil backend` as separate processes
on the `remote` bus, on free loopback ports, with a fresh "system" token for the runner
only, in a temporary directory (their logs and the audit log land there, nothing in the
source tree), stopped afterwards by pid. They are started one by one rather than through
`uw3hil sim`, whose fixed start-up waits give up on a busy machine. The run passes when its
outcome is the scenario's `expect`: "success" (the world saw the tool seized and the cable
gripped, and the arm is at rest) or "safe_failure" (not gripped, the arm at rest after a
Stop). Exit code 0 on a pass, 1 otherwise; 2 for a bad scenario.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import subprocess
import sys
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

from ..processes import free_port, stop_all, wait_for_bus, wait_for_controller, wait_for_http
from .model import Scenario, ScenarioError, emulator_config
from .operator import Operator, OperatorError
from .task import Harness, Task

# Generous: a cold start on a busy two-core machine imports OpenCV and SciPy slowly.
BUS_TIMEOUT_S, CONTROLLER_TIMEOUT_S, API_TIMEOUT_S, STOP_TIMEOUT_S = 60.0, 120.0, 300.0, 15.0
REST_RAD_S = 0.005  # true joint speeds below this: the arm is at rest
# The runner's rig tolerates a starved scheduler (two cores shared with other work): when
# the bus server is not scheduled for a few hundred ms, the backend's stale-feedback fault
# (2.5 periods, 25 ms) and the controller's watchdog (100 ms) latch faults the operator must
# clear (recoveries, reported). Here: feedback and the backend's loop at 50 Hz, 20 periods
# (400 ms), a 500 ms watchdog, the plant at 500 Hz (the least allowed): half the frames and
# CPU. The task is the same (a hydraulic arm, tau ~0.2 s). Scenario overrides come after.
RIG_ENV = {
    "UW3HIL_BACKEND__LOOP_RATE_HZ": "50.0",
    "UW3HIL_BACKEND__FEEDBACK_RATE_HZ": "50.0",
    "UW3HIL_BACKEND__FEEDBACK_JITTER_BUDGET_S": "0.2",
    "UW3HIL_EMULATOR__FEEDBACK_RATE_HZ": "50.0",
    "UW3HIL_EMULATOR__WATCHDOG_TIMEOUT_S": "0.5",
    "UW3HIL_EMULATOR__INTERNAL_RATE_HZ": "500.0",
}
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


def rig_environment(scenario: Scenario, token: str, workdir: Path, video_url: str) -> dict:
    env = {
        "UW3HIL_BACKEND__API__TOKENS": f'[{{name = "runner", role = "system", token = "{token}"}}]',
        "UW3HIL_BACKEND__API__AUDIT_DB": f'"{workdir / "audit.sqlite3"}"',
        "UW3HIL_BACKEND__STREAMS__ENABLED": "true" if scenario.video else "false",
        "UW3HIL_BACKEND__STREAMS__LEFT": f'"{video_url}/cameras/left.mjpg"',
        "UW3HIL_BACKEND__STREAMS__RIGHT": f'"{video_url}/cameras/right.mjpg"',
        **RIG_ENV,
    }
    return env | scenario.emulator_env()


@contextlib.contextmanager
def fresh_rig(scenario: Scenario, progress: Progress, keep: bool = False) -> Iterator[Rig]:
    """The rig for this scenario, up and answering; stopped on exit unless ``keep``."""
    workdir = Path(tempfile.mkdtemp(prefix="uw3hil-run-"))
    bus, api, video, harness = (free_port() for _ in range(4))
    rig = Rig(f"http://127.0.0.1:{api}", f"http://127.0.0.1:{harness}", secrets.token_hex(16))
    rig.workdir = workdir
    env = rig_environment(scenario, rig.token, workdir, f"http://127.0.0.1:{video}")
    channel, started = f"ws://127.0.0.1:{bus}/", time.monotonic()
    try:
        progress(f"starting the rig in {workdir}: bus server")
        rig.children.append(_spawn(rig, env, "bus", "--port", str(bus)))
        wait_for_bus("remote", channel, rig.children, BUS_TIMEOUT_S)
        progress("bus up; starting the emulator")
        _start_emulator(rig, scenario, env, channel, video, harness)
        progress("controller up; starting the backend")
        rig.children.append(_spawn(rig, env, "backend", *_bus(channel), "--api-port", str(api)))
        wait_for_http(f"{rig.api_url}/api/v1/health", rig.children, API_TIMEOUT_S)
    except RuntimeError as exc:
        _stop(rig.children)
        raise RigError(f"the rig did not come up: {exc}") from None
    rig.startup_s = round(time.monotonic() - started, 1)
    try:
        yield rig
    finally:
        if keep:
            pids = ", ".join(str(c.pid) for c in rig.children)
            progress(f"rig kept, pids {pids}: --api {rig.api_url} --harness {rig.harness_url}")
            progress(f"  --token {rig.token}")
        else:
            _stop(rig.children)


def _stop(children: list[subprocess.Popen]) -> None:
    """One by one, backend first: each stops cleanly while the bus is still there."""
    for child in reversed(children):
        stop_all([child], timeout=STOP_TIMEOUT_S)


def _bus(channel: str) -> tuple[str, ...]:
    return ("-i", "remote", "-c", channel)


def _spawn(rig: Rig, env: dict, name: str, *args: str) -> subprocess.Popen:
    """``python -m rig NAME ARGS``, apart from this terminal's Ctrl-C, logging to NAME.log."""
    with (rig.workdir / f"{name}.log").open("ab") as log:
        return subprocess.Popen(
            [sys.executable, "-m", "rig", name, *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=rig.workdir,
            env=os.environ | env,
            start_new_session=True,
        )


def _start_emulator(
    rig: Rig, scenario: Scenario, env: dict, channel: str, video: int, harness: int
) -> None:
    args = [*_bus(channel), "--harness-port", str(harness)]
    args += ["--video-port", str(video)] if scenario.video else ["--no-video"]
    boot_delay = 0.0
    for spec in scenario.fault_specs():
        if spec.kind == "boot-delay":  # start-up only: the emulator takes it at its start
            args += ["--fault", f"boot-delay={spec.value:g}"]
            boot_delay = max(boot_delay, spec.value)
    rig.children.append(_spawn(rig, env, "emulator", *args))
    if not wait_for_controller("remote", channel, CONTROLLER_TIMEOUT_S + boot_delay):
        raise RuntimeError("the emulator did not report its controller's status")
    wait_for_http(f"{rig.harness_url}/truth", rig.children, CONTROLLER_TIMEOUT_S)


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
    task = Task(operator, harness, scenario, scene, backend, cameras)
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
