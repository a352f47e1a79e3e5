"""`uw3hil backend` and `uw3hil assist`: the backend's loop on a bus, from the command line.

`backend` starts the backend as two processes until Ctrl-C (docs/control-loop.md): the
control loop (`uw3hil backend-loop`) and the operator station serving REST, WebSocket
and the page (`uw3hil backend-station`, docs/api.md), linked by a Unix-domain socket. It
restarts neither: if one ends, it stops the other and exits non-zero. `--no-api` runs
the loop alone, in this process, and logs its events.
`assist TAPS.json` is the whole assistance chain once: enable, estimate the
object pose from six taps, plan to the eq. 6 goal, check, go, and report as JSON.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from protocol.cli_args import add_bus_arguments, add_config_argument, bus_from_args, describe_bus
from protocol.config import load_section
from protocol.signals import StopSignals
from protocol.site import SiteConfig
from protocol.timing import freeze_startup_objects, go_realtime

from .app import Backend, load_cameras
from .config import BackendConfig
from .control.faults import fault_fields
from .control.supervisor import Activity, Mode
from .errors import BackendError
from .loop.messages import AUTHKEY_ENV, PARENT_ENV, new_authkey
from .vision import ImageTaps, Taps

log = logging.getLogger("uw3hil.backend")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    add_config_argument(parser)
    parser.add_argument("--no-api", action="store_true", help="run the control loop alone")
    parser.add_argument("--api-host", help="bind the API here (default [backend.api] host)")
    parser.add_argument("--api-port", type=int, help="API port (default [backend.api] port)")


def add_assist_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "taps",
        help='JSON: {"left": {"t": [u, v], "x": [u, v], "y": [u, v]}, "right": {...}}, '
        'optionally "holding_tool": true',
    )
    add_bus_arguments(parser)
    add_config_argument(parser)
    parser.add_argument("--timeout", type=float, default=120.0, help="give up after, s")


def open_backend(args: argparse.Namespace, config: BackendConfig | None = None) -> Backend:
    config = config or load_section("backend", BackendConfig, args.config)
    cameras = load_cameras(config, args.config)
    site = load_section("site", SiteConfig, args.config)
    return Backend(bus_from_args(args), config, cameras, site=site)


def run(args: argparse.Namespace) -> int:
    config = load_section("backend", BackendConfig, args.config)
    if args.no_api or not config.api.enabled:
        # One process, no station: all of it at real-time priority, before any thread.
        go_realtime(config.realtime_priority, "the backend")
        return run_loop(open_backend(args, config), args)
    return run_processes(args, config)


def _child(args: argparse.Namespace, command: str, *extra: str, env: dict) -> subprocess.Popen:
    """``python -m rig COMMAND`` with this one's bus and config, in its own session (a
    Ctrl-C reaches only this process, which stops the children in order)."""
    common = [f"--{k}={v}" for k in ("interface", "channel", "config") if (v := getattr(args, k))]
    quiet = ["-q"] if getattr(args, "quiet", False) else []
    return subprocess.Popen(
        [sys.executable, "-m", "rig", *quiet, command, *common, *extra],
        start_new_session=True,
        env=os.environ | env,
    )


def run_processes(args: argparse.Namespace, config: BackendConfig) -> int:
    """The loop process and the station process until Ctrl-C/SIGTERM (0), or until one
    of them ends by itself (1: the other is stopped, neither is restarted)."""
    private = None if config.loop.socket else tempfile.mkdtemp(prefix="uw3hil-backend-")
    socket = config.loop.socket or os.path.join(private, "loop.sock")
    env = {AUTHKEY_ENV: new_authkey(), PARENT_ENV: str(os.getpid())}  # never on disk
    api = [f"--api-{k}={v}" for k in ("host", "port") if (v := getattr(args, f"api_{k}"))]
    stopping = StopSignals()
    children: dict[str, subprocess.Popen] = {}
    try:
        children["control loop"] = _child(args, "backend-loop", "--loop-socket", socket, env=env)
        children["station"] = _child(
            args, "backend-station", "--loop-socket", socket, *api, env=env
        )
        log.info(
            "backend: control loop pid %d, station pid %d",
            children["control loop"].pid,
            children["station"].pid,
        )
        while not stopping.wait(0.1):
            for name, child in children.items():
                if child.poll() is not None:
                    log.error("the %s (pid %d) exited with %s", name, child.pid, child.returncode)
                    return 1
        return 0
    finally:
        _stop_children(list(children.values()))
        if private is not None:
            shutil.rmtree(private, ignore_errors=True)


def _stop_children(children: list[subprocess.Popen], timeout: float = 5.0) -> None:
    """The station first (its last stop still reaches a running loop), then the loop."""
    for child in reversed(children):
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        try:
            child.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def run_loop(backend: Backend, args: argparse.Namespace) -> int:
    stop = StopSignals()
    freeze_startup_objects()
    backend.start()
    log.info(
        "backend loop running at %.0f Hz on %s", backend.config.loop_rate_hz, describe_bus(args)
    )
    seen = 0
    try:
        while not stop.wait(0.2):
            for event in backend.supervisor.events_after(seen):
                log.info("%s: %s", event.kind, event.text)
                seen = event.seq
    finally:
        backend.close()
    return 0


def read_taps(path: str) -> tuple[Taps, bool]:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        taps = Taps(
            *(ImageTaps(*(tuple(data[side][k]) for k in "txy")) for side in ("left", "right"))
        )
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: expected left/right taps t, x, y as [u, v]: {exc}") from None
    return taps, bool(data.get("holding_tool", False))


def run_assist(args: argparse.Namespace) -> int:
    taps, holding_tool = read_taps(args.taps)
    config = load_section("backend", BackendConfig, args.config)
    # It commands the arm as the backend does: the same priority, before any thread.
    go_realtime(config.realtime_priority, "uw3hil assist")
    backend = open_backend(args, config)
    freeze_startup_objects()
    backend.start()
    try:
        report = assist_once(backend, taps, holding_tool, args.timeout)
    finally:
        backend.close()
    print(json.dumps(report, indent=2))
    return 0 if report["result"] == "goal reached" else 1


def assist_once(backend: Backend, taps: Taps, holding_tool: bool, timeout: float) -> dict:
    """Enable, estimate, plan, go and wait; a dict of what happened, never an exception
    for a refusal (the reason is in the report)."""
    if not backend.wait(lambda b: b.state is not None and b.state.status is not None, 5.0):
        return {"result": "refused", "reason": "no controller on the bus"}
    try:
        if not backend.enable():
            fault = backend.fault
            return {"result": "refused", "reason": fault.text if fault else "enable failed"}
        estimate = backend.estimate(taps)
        backend.set_mode(Mode.ASSIST)
        backend.set_tool_possession(holding_tool)
        target = backend.target(estimate)
        plan = backend.plan(target)
        backend.go()
    except (BackendError, ValueError) as exc:
        return {"result": "refused", "reason": str(exc)}
    finished = backend.wait(lambda b: b.activity == Activity.HOLD or b.fault is not None, timeout)
    result = backend.supervisor.last_result
    reached = finished and backend.fault is None and result is not None and result.reached
    report = {
        "result": "goal reached" if reached else "aborted",
        **fault_fields(backend.fault),
        "events": [f"{e.kind}: {e.text}" for e in backend.supervisor.events],
        "duration_s": round(plan.duration_s, 3),
        "estimate": {
            "position_m": np.round(estimate.position, 5).tolist(),
            "ray_gap_mm": round(estimate.ray_gap_m * 1000, 3),
            "kept": estimate.kept,
        },
        "goal_position_m": np.round(target.goal[:3, 3], 5).tolist(),
    }
    if result is not None:
        report |= {
            "final_position_error_mm": round(result.position_error_m * 1000, 3),
            "final_rotation_error_deg": round(math.degrees(result.rotation_error_rad), 4),
            "max_tracking_error_mm": round(result.max_tracking_error_m * 1000, 2),
        }
    return report
