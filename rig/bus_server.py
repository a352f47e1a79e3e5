"""`uw3hil bus`: a loopback python-can-remote server sharing one CAN channel between
processes; the rig's bus where the kernel has no SocketCAN."""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from can_remote.server import RemoteServer

from protocol.bus import REMOTE_PORT, VIRTUAL_CHANNEL
from protocol.signals import StopSignals
from protocol.timing import go_realtime

log = logging.getLogger("uw3hil.bus")

REALTIME_PRIORITY = 10
"""The wire must be as timely as the nodes on it: at normal priority a busy machine (a
browser decoding both videos, say) holds the relay back for longer than the backend's
stale-feedback limit, which is then a fault of the bus, not of the controller."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (loopback)")
    parser.add_argument("--port", type=int, default=REMOTE_PORT, help="TCP port")
    parser.add_argument(
        "--serve-interface",
        default="virtual",
        help="the python-can interface the server bridges (virtual: a shared in-memory bus)",
    )
    parser.add_argument("--serve-channel", default=VIRTUAL_CHANNEL, help="its channel")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=REALTIME_PRIORITY,
        help="SCHED_FIFO priority of the server's threads where allowed, 0 = normal "
        f"(default {REALTIME_PRIORITY}, as the emulator's and the backend's loops)",
    )


# A client that goes away (a node stopped, or killed by a fault test) breaks its
# connection's threads in the server with these: a line in the log, not a traceback.
GONE = OSError  # a broken pipe, a reset, "transport endpoint is not connected"


class BusServer(RemoteServer):
    def handle_error(self, request: object, client_address: tuple) -> None:
        exc = sys.exc_info()[1]
        if isinstance(exc, GONE):
            log.info("client %s:%d went away (%s)", *client_address[:2], exc)
        else:
            super().handle_error(request, client_address)


def _quiet_gone_clients(hook: threading.ExceptHookArgs) -> None:
    if isinstance(hook.exc_value, GONE):
        log.info("a client's sender stopped: %s", hook.exc_value)
    else:
        threading.__excepthook__(hook)


def run(args: argparse.Namespace) -> int:
    for name in ("can_remote", "can_remote.server", "can_remote.protocol"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # Every client connection opens its own bus on this one channel; for `virtual`
    # that is what joins them into one bus.
    threading.excepthook = _quiet_gone_clients
    server = BusServer(
        args.host, args.port, interface=args.serve_interface, channel=args.serve_channel
    )
    go_realtime(args.realtime_priority, "the bus server")  # its client threads inherit it
    stop = StopSignals()
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    log.info(
        "CAN bus server on ws://%s:%d/ (%s channel %r)",
        args.host,
        server.server_port,
        args.serve_interface,
        args.serve_channel,
    )
    stop.wait()
    server.shutdown()
    server.server_close()
    return 0
