"""`uw3hil emulator`: run the emulated UW3 controller on a CAN bus until stopped."""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import sys
import threading

from protocol.cli_args import add_bus_arguments, add_config_argument, bus_from_args, describe_bus
from protocol.config import load_section

from .config import EmulatorConfig
from .faults import KINDS, FaultSpec
from .node import EmulatorNode

log = logging.getLogger("uw3hil.emulator")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    add_config_argument(parser)
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault, KIND[=VALUE][@START][+DURATION]; KIND: " + ", ".join(KINDS),
    )
    parser.add_argument("--seed", type=int, help="seed the resolver noise (reproducible runs)")


def load_config(args: argparse.Namespace) -> EmulatorConfig:
    config = load_section("emulator", EmulatorConfig, args.config)
    updates = {}
    if args.fault:
        for spec in args.fault:
            FaultSpec.parse(spec)  # refuse a bad spec before anything starts
        updates["faults"] = [*config.faults, *args.fault]
    if args.seed is not None:
        updates["resolver"] = config.resolver.model_copy(update={"seed": args.seed})
    return config.model_copy(update=updates)


def run(args: argparse.Namespace) -> int:
    config = load_config(args)
    bus = bus_from_args(args)
    stopped = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopped.set())
    # The receive thread must hand the GIL to the control loop within its period.
    sys.setswitchinterval(min(sys.getswitchinterval(), 1.0 / config.internal_rate_hz))
    try:
        node = EmulatorNode(bus, config)
        gc.freeze()  # start-up objects never need collecting; keeps GC pauses short
        node.start()
        log.info(
            "UW3 emulator running on %s (%.0f Hz internal, %.0f Hz feedback)",
            describe_bus(args),
            config.internal_rate_hz,
            config.feedback_rate_hz,
        )
        stopped.wait()
        node.stop()
    finally:
        bus.shutdown()
    return 0
