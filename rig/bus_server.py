"""`uw3hil bus`: a loopback python-can-remote server sharing one CAN channel between
processes; the rig's bus where the kernel has no SocketCAN. The relay itself
(rig/bus_relay.py) is the bus; with ``--serve-interface`` it also bridges a real one.

Whoever joins the bus can move the arm, so the server admits only clients that bring the
bus token (protocol/bus_token.py), serves nothing else (python-can-remote's own trace page
is not served), and listens on loopback: another address needs ``--allow-remote`` and a
token given on purpose (``$UW3HIL_BUS_TOKEN`` or ``--token-file``), never a generated one.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
from pathlib import Path

import can

from protocol import bus_token
from protocol.bus import REMOTE_PORT, VIRTUAL_CHANNEL
from protocol.errors import ConfigError
from protocol.signals import StopSignals
from protocol.timing import freeze_startup_objects, go_realtime

from .bus_relay import BusRelay

log = logging.getLogger("uw3hil.bus")

REALTIME_PRIORITY = 10
"""The wire must be as timely as the nodes on it: at normal priority a busy machine (a
browser decoding both videos, say) holds the relay back for longer than the backend's
stale-feedback limit, which is then a fault of the bus, not of the controller."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (loopback)")
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a --host other than loopback (needs a token of your own)",
    )
    parser.add_argument(
        "--token-file",
        type=Path,
        help=f"the bus token's file (default ${bus_token.TOKEN_ENV}, else"
        f" {bus_token.token_file()}, created if missing)",
    )
    parser.add_argument("--port", type=int, default=REMOTE_PORT, help="TCP port")
    parser.add_argument(
        "--serve-interface",
        default="virtual",
        help="a python-can interface to bridge the clients to (default virtual: the relay"
        " alone is the bus)",
    )
    parser.add_argument("--serve-channel", default=VIRTUAL_CHANNEL, help="its channel")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=REALTIME_PRIORITY,
        help="SCHED_FIFO priority of the server's threads where allowed, 0 = normal "
        f"(default {REALTIME_PRIORITY}, as the emulator's and the backend's loops)",
    )


LOOPBACK = ("127.0.0.1", "::1", "localhost")
REFUSALS_LOGGED_PER_CLIENT = 1


class Refusals:
    """Log a refused client once per address, then count: a stranger retrying in a loop
    must not fill the disk."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def __call__(self, client_address: tuple) -> None:
        host = client_address[0]
        self.counts[host] = self.counts.get(host, 0) + 1
        if self.counts[host] <= REFUSALS_LOGGED_PER_CLIENT:
            log.warning("refused a bus client from %s: no valid bus token", host)


def server_token(host: str, allow_remote: bool, token_file: Path | None) -> str:
    """The token clients must bring; a non-loopback address needs one given on purpose."""
    if host not in LOOPBACK:
        if not allow_remote:
            raise ConfigError(
                f"--host {host} is not loopback: the bus would be open to the network;"
                " give --allow-remote and a token of your own to mean it"
            )
        if token_file is not None:
            given = bus_token.read_token(token_file)
        else:  # the environment's, not the generated file's
            named = os.environ.get(bus_token.TOKEN_ENV) or os.environ.get(bus_token.TOKEN_FILE_ENV)
            given = bus_token.read_token() if named else None
        if not given:
            raise ConfigError(
                f"--host {host} needs a token given on purpose: ${bus_token.TOKEN_ENV} or"
                " --token-file"
            )
        return given
    return bus_token.ensure_token(token_file)


def _token_source(token_file: Path | None) -> str:
    """Where the clients find the token (never the token itself: this goes in the log)."""
    if token_file is not None:
        return f"from {token_file}"
    if os.environ.get(bus_token.TOKEN_ENV):
        return f"${bus_token.TOKEN_ENV}"
    named = os.environ.get(bus_token.TOKEN_FILE_ENV)
    return f"from {named or bus_token.token_file()}"


def run(args: argparse.Namespace) -> int:
    token = server_token(args.host, args.allow_remote, args.token_file)
    bridged = None
    if args.serve_interface != "virtual":  # `virtual`: the relay itself is the bus
        bridged = can.Bus(interface=args.serve_interface, channel=args.serve_channel)
    relay = BusRelay(
        args.host,
        args.port,
        admits=lambda path: bus_token.admits(path, token),
        refused=Refusals(),
        bridged=bridged,
        channel_info=f"uw3hil bus ({args.serve_interface} channel {args.serve_channel!r})",
    )
    go_realtime(args.realtime_priority, "the bus server")  # its relay thread inherits it
    stop = StopSignals()
    freeze_startup_objects()  # every frame of the rig passes here: no long sweeps
    thread = threading.Thread(target=relay.serve_forever, name="relay", daemon=True)
    thread.start()
    log.info(
        "CAN bus server on ws://%s:%d/ (%s channel %r); clients bring the bus token (%s)",
        args.host,
        relay.server_port,
        args.serve_interface,
        args.serve_channel,
        _token_source(args.token_file),
    )
    stop.wait()
    relay.shutdown()
    thread.join(5.0)
    if bridged is not None:
        bridged.shutdown()
    return 0
