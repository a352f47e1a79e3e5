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
import time

from backend.api.security import generate_tokens
from backend.config import BackendConfig
from emulator.config import EmulatorConfig
from protocol.bus import resolve
from protocol.cli_args import add_bus_arguments, add_config_argument
from protocol.config import load_section

from .processes import Rig, RigError, RigOptions, start_rig, stop_rig
from .recording import RunRecording

log = logging.getLogger("uw3hil.sim")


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
    emulator = load_section("emulator", EmulatorConfig, args.config)
    backend = load_section("backend", BackendConfig, args.config)
    video_port = args.video_port or emulator.video.port
    harness_port = args.harness_port or emulator.harness.port
    api_port = args.api_port or backend.api.port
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
    env, token = {}, None
    if not args.no_backend:
        env, token = backend_environment(f"http://{emulator.video.host}:{video_port}", backend)
    options = RigOptions(
        interface=spec.interface,
        channel=spec.channel,
        video=emulator.video.enabled,
        harness=emulator.harness.enabled,
        backend=not args.no_backend,
        emulator_args=tuple(a for f in args.fault for a in ("--fault", f)),
        config=args.config,
        settings=env,
        quiet=False,
        api_port=api_port,
        video_port=video_port,
        harness_port=harness_port,
    )
    rig = None
    try:
        rig = start_rig(options, recording)
        _announce(rig, spec, emulator, backend, token)
        while not stopping:
            if dead := rig.dead():
                code = rig.processes[dead[0]].returncode
                if dead == ["bus"] and "bus" in rig.starters:
                    # The bus holds no state: a new one on the same port, and the nodes
                    # reconnect. The controller has stopped on its watchdog meanwhile, and
                    # the backend latched the gap: nothing moves until Enable.
                    log.error("the bus server exited with %s: starting it again", code)
                    rig.restart("bus")
                    continue
                log.error("child %s exited with %s", dead[0], code)
                return 1
            time.sleep(0.2)
        return 0
    except RigError as exc:
        log.error("%s", exc)
        return 1
    finally:
        if recording:
            recording.stop_can()  # before the children: the bus server goes with them
        if rig is not None:
            stop_rig(rig)
        if recording:
            recording.close(rig.children if rig is not None else ())


def _announce(rig: Rig, spec, emulator: EmulatorConfig, backend: BackendConfig, token) -> None:
    pids = ", ".join(f"{name} pid {p.pid}" for name, p in rig.processes.items())
    print(f"uw3hil sim: rig up on {spec.describe()} ({pids}); Ctrl-C stops it", flush=True)
    if rig.api_url is not None:
        api_url = f"http://{backend.api.host}:{rig.api_url.rsplit(':', 1)[-1]}"
        fragment = f"/#token={token}" if token else "/"
        print(f"  page:      {api_url}{fragment}", flush=True)
        print(f"  api:       {api_url}/api/v1/openapi.json (with a token)", flush=True)
    print(f"  watch it:  uw3hil can monitor -i {spec.interface} -c {spec.channel}", flush=True)
    if rig.video_url is not None:
        print(f"  cameras:   {rig.video_url}/cameras", flush=True)
    if rig.harness_url is not None:
        print(f"  harness:   {rig.harness_url}/truth (simulation truth, for tests)", flush=True)
