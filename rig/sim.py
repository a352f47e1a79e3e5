"""`uw3hil sim`: the whole rig as separate processes, stopped together on Ctrl-C.

Starts the loopback bus server (unless SocketCAN or another configured bus is used), the
emulator and the backend (control loop + operator station), each as its own OS process,
exactly as they run on a real rig; waits until each is healthy and prints where to go.
Exits non-zero as soon as a child dies.

Without configured API tokens it makes fresh random ones for this run and prints the
operator's page URL with the token in its fragment (never sent to a server).
"""

from __future__ import annotations

import argparse
import logging
import signal
import subprocess
import time

from backend.api.security import generate_tokens
from backend.config import BackendConfig
from emulator.config import EmulatorConfig
from protocol.bus import resolve
from protocol.cli_args import add_bus_arguments, add_config_argument
from protocol.config import load_section

from .processes import spawn, stop_all, wait_for_bus, wait_for_controller, wait_for_http
from .recording import RunRecording

log = logging.getLogger("uw3hil.sim")
STARTUP_TIMEOUT_S = 60.0  # generous: a loaded machine starts the cameras slowly


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    add_config_argument(parser)
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="passed on to the emulator (see `uw3hil emulator --help`)",
    )
    parser.add_argument("--api-port", type=int, help="the page and API (default [backend.api])")
    parser.add_argument("--video-port", type=int, help="camera streams (default [emulator.video])")
    parser.add_argument("--harness-port", type=int, help="test harness (default [emulator])")
    parser.add_argument("--no-backend", action="store_true", help="bus and emulator only")
    parser.add_argument(
        "--record",
        metavar="DIR",
        help="record the run: DIR/can.log, DIR/can.asc and DIR/events.jsonl (for `uw3hil replay`)",
    )


def backend_environment(
    video_url: str, backend: BackendConfig
) -> tuple[dict[str, str], str | None]:
    """The backend child's environment: camera URLs matching the emulator's, and tokens
    for this run unless some are configured; plus the operator token to print, if made."""
    env = {
        "UW3HIL_BACKEND__STREAMS__LEFT": f'"{video_url}/cameras/left.mjpg"',
        "UW3HIL_BACKEND__STREAMS__RIGHT": f'"{video_url}/cameras/right.mjpg"',
    }
    if backend.api.tokens or backend.api.tokens_file:
        return env, None
    tokens = generate_tokens()
    env["UW3HIL_BACKEND__API__TOKENS"] = (
        "["
        + ", ".join(
            f'{{name = "{t.name}", role = "{t.role}", token = "{t.token}"}}' for t in tokens
        )
        + "]"
    )
    operator = next(t.token for t in tokens if t.role == "operator")
    return env, operator


def run(args: argparse.Namespace) -> int:
    spec = resolve(args.interface, args.channel)
    bus_args = ["--interface", spec.interface, "--channel", spec.channel]
    config_args = ["--config", args.config] if args.config else []
    emulator = load_section("emulator", EmulatorConfig, args.config)
    backend = load_section("backend", BackendConfig, args.config)
    video_port = args.video_port or emulator.video.port
    harness_port = args.harness_port or emulator.harness.port
    api_port = args.api_port or backend.api.port
    children: list[subprocess.Popen] = []
    stopping = False

    def stop(*_: object) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    recording = None
    if args.record:
        ports_used = {"video": video_port, "harness": harness_port, "api": api_port}
        recording = RunRecording(args.record, spec, ports=ports_used, faults=args.fault)
    try:
        if spec.interface == "remote" and spec.channel.startswith("ws://127.0.0.1"):
            port = spec.channel.rstrip("/").rsplit(":", 1)[-1]
            children.append(spawn("bus", "--port", port))
            if recording:
                recording.child_started(children[-1])
            wait_for_bus(spec.interface, spec.channel, children, timeout=10)
        faults = [a for f in args.fault for a in ("--fault", f)]
        ports = ["--video-port", str(video_port), "--harness-port", str(harness_port)]
        children.append(spawn("emulator", *bus_args, *config_args, *ports, *faults))
        if recording:
            recording.child_started(children[-1])
        if not wait_for_controller(spec.interface, spec.channel, timeout=STARTUP_TIMEOUT_S):
            log.error("the emulator did not come up on %s", spec.describe())
            return 1
        if recording:
            recording.start_can()
        token = None
        api_url = f"http://{backend.api.host}:{api_port}"
        if not args.no_backend:
            video_url = f"http://{emulator.video.host}:{video_port}"
            env, token = backend_environment(video_url, backend)
            api_args = ["--api-port", str(api_port)]
            children.append(spawn("backend", *bus_args, *config_args, *api_args, env=env))
            if recording:
                recording.child_started(children[-1])
            wait_for_http(f"{api_url}/api/v1/health", children, STARTUP_TIMEOUT_S)
        pids = ", ".join(f"{c.args[3]} pid {c.pid}" for c in children)
        print(f"uw3hil sim: rig up on {spec.describe()} ({pids}); Ctrl-C stops it", flush=True)
        if not args.no_backend:
            fragment = f"/#token={token}" if token else "/"
            print(f"  page:      {api_url}{fragment}", flush=True)
            print(f"  api:       {api_url}/docs", flush=True)
        print(f"  watch it:  uw3hil can monitor -i {spec.interface} -c {spec.channel}", flush=True)
        if emulator.video.enabled:
            print(f"  cameras:   http://{emulator.video.host}:{video_port}/cameras", flush=True)
        if emulator.harness.enabled:
            print(
                f"  harness:   http://{emulator.harness.host}:{harness_port}/truth"
                " (simulation truth, for tests)",
                flush=True,
            )
        while not stopping:
            for child in children:
                if child.poll() is not None:
                    log.error("child %s exited with %s", child.args[3], child.returncode)
                    return 1
            time.sleep(0.2)
        return 0
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    finally:
        if recording:
            recording.stop_can()  # before the children: the bus server goes with them
        stop_all(children)
        if recording:
            recording.close(children)
