"""`uw3hil backend-station` (started by `uw3hil backend`): the operator station's process.

FastAPI and uvicorn, the WebSocket, tokens, the control lock, the audit, the camera
streams, estimation and planning, with a `LoopClient` to the loop process and a CAN
connection of its own for e-stops. At a real-time priority below the loop's where allowed
(`[backend.loop] station_realtime_priority`).
"""

from __future__ import annotations

import argparse
import logging

from protocol.cli_args import add_bus_arguments, add_config_argument, bus_from_args
from protocol.config import load_section
from protocol.site import SiteConfig
from protocol.timing import freeze_startup_objects, go_realtime

from ..app import load_cameras
from ..config import BackendConfig
from .client import LoopClient
from .messages import authkey_from_env, end_with_parent
from .process import add_loop_socket_argument
from .station_bus import RECEIVE_NOTHING

log = logging.getLogger("uw3hil.backend.station")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    add_config_argument(parser)
    add_loop_socket_argument(parser)
    parser.add_argument("--api-host", help="bind the API here (default [backend.api] host)")
    parser.add_argument("--api-port", type=int, help="API port (default [backend.api] port)")


def run(args: argparse.Namespace) -> int:
    end_with_parent()
    config = load_section("backend", BackendConfig, args.config)
    overrides = {"host": args.api_host, "port": args.api_port}
    api = config.api.model_copy(update={k: v for k, v in overrides.items() if v is not None})
    config = config.model_copy(update={"api": api})
    # The whole process before any thread starts; below the loop's priority, so that on
    # a busy machine the loop still runs first and the station before ordinary work.
    go_realtime(config.loop.station_realtime_priority, "the operator station")
    from ..api.server import build_station, serve  # FastAPI only where it is served

    cameras = load_cameras(config, args.config)
    bus = bus_from_args(args, can_filters=RECEIVE_NOTHING)
    site = load_section("site", SiteConfig, args.config)
    client = LoopClient(args.loop_socket, authkey_from_env(), config, bus, cameras, site)
    station = build_station(client, api)  # refuses a configuration without tokens
    freeze_startup_objects()  # a STOP is not held up by a sweep over FastAPI's modules
    client.start()
    try:
        serve(station)
    finally:
        client.close()
        station.audit.close()
    return 0
