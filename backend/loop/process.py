"""`uw3hil backend-loop` (started by `uw3hil backend`): the control loop's process.

CAN I/O, the supervisor, the controllers, the WDLS IK and the assisted motion, at
real-time priority where allowed, serving the station over a Unix-domain socket. No
camera streams, no HTTP: nothing else shares this interpreter.
"""

from __future__ import annotations

import argparse
import logging
import time

from protocol.cli_args import add_bus_arguments, add_config_argument, bus_from_args, describe_bus
from protocol.config import load_section
from protocol.signals import StopSignals
from protocol.site import SiteConfig
from protocol.timing import freeze_startup_objects, go_realtime

from ..app import Backend
from ..config import BackendConfig
from .messages import authkey_from_env, end_with_parent
from .server import LoopServer

log = logging.getLogger("uw3hil.backend.loop")


def add_loop_socket_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--loop-socket", required=True, metavar="PATH", help="the loop's Unix-domain socket"
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    add_config_argument(parser)
    add_loop_socket_argument(parser)


def run(args: argparse.Namespace) -> int:
    config = load_section("backend", BackendConfig, args.config)
    authkey = authkey_from_env()
    # The whole process, before any thread starts (they inherit it); no station shares it.
    go_realtime(config.realtime_priority, "the control loop process")
    stop = StopSignals()
    end_with_parent()
    site = load_section("site", SiteConfig, args.config)
    backend = Backend(bus_from_args(args), config, site=site)
    server = LoopServer(backend, args.loop_socket, authkey, config.loop)
    freeze_startup_objects()
    backend.start(streams=False)
    server.start()
    log.info(
        "control loop running at %.0f Hz on %s, serving %s",
        config.loop_rate_hz,
        describe_bus(args),
        args.loop_socket,
    )
    try:
        stop.wait()
        # Leaving: the controller's HOLD first, rather than its watchdog after us.
        backend.stop("the control loop process is ending")
        time.sleep(3 * backend.runner.period)
    finally:
        server.close()
        backend.close()
    return 0
