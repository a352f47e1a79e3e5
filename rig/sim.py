"""`uw3hil sim`: the whole rig as separate processes, stopped together on Ctrl-C.

Starts the loopback bus server (unless SocketCAN or another configured bus is used),
then the emulator, each as its own OS process, exactly as they run on a real rig. Exits
non-zero as soon as a child dies.
"""

from __future__ import annotations

import argparse
import logging
import signal
import subprocess
import time

from emulator.config import EmulatorConfig
from protocol.bus import resolve
from protocol.cli_args import add_bus_arguments, add_config_argument
from protocol.config import load_section

from .processes import spawn, stop_all, wait_for_bus, wait_for_controller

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


def run(args: argparse.Namespace) -> int:
    spec = resolve(args.interface, args.channel)
    bus_args = ["--interface", spec.interface, "--channel", spec.channel]
    config_args = ["--config", args.config] if args.config else []
    children: list[subprocess.Popen] = []
    stopping = False

    def stop(*_: object) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    try:
        if spec.interface == "remote" and spec.channel.startswith("ws://127.0.0.1"):
            port = spec.channel.rstrip("/").rsplit(":", 1)[-1]
            children.append(spawn("bus", "--port", port))
            wait_for_bus(spec.interface, spec.channel, children, timeout=10)
        faults = [a for f in args.fault for a in ("--fault", f)]
        children.append(spawn("emulator", *bus_args, *config_args, *faults))
        if not wait_for_controller(spec.interface, spec.channel, timeout=15):
            log.error("the emulator did not come up on %s", spec.describe())
            return 1
        pids = ", ".join(f"{c.args[3]} pid {c.pid}" for c in children)
        print(f"uw3hil sim: rig up on {spec.describe()} ({pids}); Ctrl-C stops it", flush=True)
        print(f"  watch it:  uw3hil can monitor -i {spec.interface} -c {spec.channel}", flush=True)
        emulator = load_section("emulator", EmulatorConfig, args.config)
        if emulator.video.enabled:
            print(
                f"  cameras:   http://{emulator.video.host}:{emulator.video.port}/cameras",
                flush=True,
            )
        if emulator.harness.enabled:
            print(
                f"  harness:   http://{emulator.harness.host}:{emulator.harness.port}/truth"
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
    finally:
        stop_all(children)
