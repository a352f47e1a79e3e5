"""`uw3hil bus`: a loopback python-can-remote server sharing one CAN channel between
processes; the rig's bus where the kernel has no SocketCAN.

Whoever joins the bus can move the arm, so the server admits only clients that bring the
bus token (protocol/bus_token.py), serves nothing else (python-can-remote's own trace page
is not served), and listens on loopback: another address needs ``--allow-remote`` and a
token given on purpose (``$UW3HIL_BUS_TOKEN`` or ``--token-file``), never a generated one.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from pathlib import Path

from can_remote.server import ClientRequestHandler, RemoteServer

from protocol import bus_token
from protocol.bus import REMOTE_PORT, VIRTUAL_CHANNEL
from protocol.errors import ConfigError
from protocol.signals import StopSignals
from protocol.timing import go_realtime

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


LOOPBACK = ("127.0.0.1", "::1", "localhost")
REFUSALS_LOGGED_PER_CLIENT = 1


class TokenHandler(ClientRequestHandler):
    """A CAN client over WebSocket with the bus token as its path, or nothing."""

    server: BusServer

    def do_GET(self) -> None:
        if self.headers.get("Upgrade", "").lower() != "websocket":
            self.send_error(404, "only CAN clients (WebSocket) are served here")
            return
        if not bus_token.admits(self.path, self.server.token):
            self.server.refused(self.client_address)
            self.send_error(401, "a valid bus token is needed as the URL path")
            return
        self.start_websocket()


class BusServer(RemoteServer):
    def __init__(self, host: str, port: int, token: str, **config: object) -> None:
        self.token = token
        self._refused: dict[str, int] = {}
        super().__init__(host, port, **config)
        self.RequestHandlerClass = TokenHandler

    def refused(self, client_address: tuple) -> None:
        """Log a refused client once per address, then count: a stranger retrying in a
        loop must not fill the disk."""
        host = client_address[0]
        count = self._refused.get(host, 0) + 1
        self._refused[host] = count
        if count <= REFUSALS_LOGGED_PER_CLIENT:
            log.warning("refused a bus client from %s: no valid bus token", host)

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
    for name in ("can_remote", "can_remote.server", "can_remote.protocol"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # Every client connection opens its own bus on this one channel; for `virtual`
    # that is what joins them into one bus.
    threading.excepthook = _quiet_gone_clients
    token = server_token(args.host, args.allow_remote, args.token_file)
    server = BusServer(
        args.host, args.port, token, interface=args.serve_interface, channel=args.serve_channel
    )
    go_realtime(args.realtime_priority, "the bus server")  # its client threads inherit it
    stop = StopSignals()
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    log.info(
        "CAN bus server on ws://%s:%d/ (%s channel %r); clients bring the bus token (%s)",
        args.host,
        server.server_port,
        args.serve_interface,
        args.serve_channel,
        _token_source(args.token_file),
    )
    stop.wait()
    server.shutdown()
    server.server_close()
    return 0
