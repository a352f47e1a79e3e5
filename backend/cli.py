"""`uw3hil backend` and `uw3hil assist`: the backend's loop on a bus, from the command line.

`backend` runs the control loop and serves the operator station (REST, WebSocket and the
page, docs/api.md) until Ctrl-C; `--no-api` runs the loop alone and logs its events.
`assist TAPS.json` is the whole assistance chain once: enable, estimate the
object pose from six taps, plan to the eq. 6 goal, check, go, and report as JSON.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import threading
from pathlib import Path

import numpy as np

from protocol.cli_args import add_bus_arguments, add_config_argument, bus_from_args, describe_bus
from protocol.config import load_section
from protocol.timing import go_realtime

from .app import Backend, load_cameras
from .config import BackendConfig
from .control.supervisor import Activity, Mode
from .errors import BackendError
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
    return Backend(bus_from_args(args), config, cameras)


def run(args: argparse.Namespace) -> int:
    config = load_section("backend", BackendConfig, args.config)
    # The whole process, before any thread starts (they inherit it): the API's threads
    # share the GIL with the control loop, and one preempted while holding it at normal
    # priority would hold the real-time loop back with it.
    go_realtime(config.realtime_priority, "the backend")
    if args.no_api or not config.api.enabled:
        return run_loop(open_backend(args, config), args)
    overrides = {"host": args.api_host, "port": args.api_port}
    api = config.api.model_copy(update={k: v for k, v in overrides.items() if v is not None})
    config = config.model_copy(update={"api": api})
    from .api.server import build_station, serve  # FastAPI only where it is served

    backend = open_backend(args, config)
    station = build_station(backend, api)  # refuses a configuration without tokens
    backend.start()
    log.info("backend loop running at %.0f Hz on %s", config.loop_rate_hz, describe_bus(args))
    try:
        serve(station)
    finally:
        backend.close()
        station.audit.close()
        backend.hardware.client.bus.shutdown()
    return 0


def run_loop(backend: Backend, args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    backend.start()
    log.info(
        "backend loop running at %.0f Hz on %s", backend.config.loop_rate_hz, describe_bus(args)
    )
    seen = 0
    try:
        while not stop.wait(0.2):
            events = list(backend.supervisor.events)
            for event in events[seen:]:
                log.info("%s: %s", event.kind, event.text)
            seen = len(events)
    finally:
        backend.close()
        backend.hardware.client.bus.shutdown()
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
    backend = open_backend(args)
    backend.start()
    try:
        report = assist_once(backend, taps, holding_tool, args.timeout)
    finally:
        backend.close()
        backend.hardware.client.bus.shutdown()
    print(json.dumps(report, indent=2))
    return 0 if report["result"] == "goal reached" else 1


def assist_once(backend: Backend, taps: Taps, holding_tool: bool, timeout: float) -> dict:
    """Enable, estimate, plan, go and wait; a dict of what happened, never an exception
    for a refusal (the reason is in the report)."""
    if not backend.wait(lambda b: b.state is not None and b.state.status is not None, 5.0):
        return {"result": "refused", "reason": "no controller on the bus"}
    try:
        if not backend.enable():
            return {"result": "refused", "reason": backend.fault or "enable failed"}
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
        "fault": backend.fault,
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
