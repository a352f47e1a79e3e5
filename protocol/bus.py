"""One factory for every CAN bus of the rig, honouring python-can's configuration.

Precedence: explicit arguments, then python-can's own chain (``can.rc``, the
``CAN_INTERFACE`` / ``CAN_CHANNEL`` environment variables, ``~/.canrc`` and friends).
When none of them names an interface, the rig's default applies: SocketCAN on
``vcan0`` where this kernel has it, else the loopback `uw3hil bus` server over
python-can-remote.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from . import bus_token
from .errors import BusUnavailable
from .resilient_bus import ResilientBus

REMOTE_PORT = 54701
DEFAULT_REMOTE_CHANNEL = f"ws://127.0.0.1:{REMOTE_PORT}/"
VIRTUAL_CHANNEL = "uw3"


@dataclass(frozen=True)
class BusSpec:
    """Which interface and channel to open, and the other python-can options."""

    interface: str
    channel: str
    options: tuple[tuple[str, Any], ...] = ()

    def describe(self) -> str:
        return f"interface {self.interface!r}, channel {self.channel!r}"


def socketcan_available(channel: str = "vcan0") -> bool:
    """True when the kernel speaks AF_CAN and the network interface exists."""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return Path("/sys/class/net", channel).exists()


def resolve(interface: str | None = None, channel: str | None = None, **options: Any) -> BusSpec:
    """Merge arguments with python-can's configuration and the rig's defaults."""
    given = {k: v for k, v in {"interface": interface, "channel": channel}.items() if v}
    try:
        config = dict(can.util.load_config(config={**options, **given}))
    except can.CanInterfaceNotImplementedError as exc:
        # python-can raises this both for an unknown name and for no name at all.
        named = given.get("interface") or os.environ.get("CAN_INTERFACE")
        if named:
            raise BusUnavailable(
                f"unknown CAN interface {named!r}; known: {', '.join(sorted(can.VALID_INTERFACES))}"
            ) from None
        if "none" not in str(exc).lower():
            raise BusUnavailable(str(exc)) from None
        config = {**options, "channel": given.get("channel") or os.environ.get("CAN_CHANNEL")}
    interface = config.pop("interface", None)
    channel = config.pop("channel", None)
    if not interface:
        interface = "socketcan" if socketcan_available() else "remote"
    if not channel:
        channel = {"socketcan": "vcan0", "remote": DEFAULT_REMOTE_CHANNEL}.get(
            interface, VIRTUAL_CHANNEL
        )
    options = {k: v for k, v in config.items() if v is not None}
    return BusSpec(str(interface), str(channel), tuple(sorted(options.items())))


def open_bus(
    interface: str | None = None,
    channel: str | None = None,
    reconnect: bool = False,
    **options: Any,
) -> can.BusABC:
    """Open a bus; an unreachable one raises `BusUnavailable` naming interface and channel.
    With ``reconnect`` (the rig's programs), a link that breaks later is reconnected
    (`ResilientBus`) instead of failing every call from then on."""
    spec = resolve(interface, channel, **options)
    if reconnect:
        return ResilientBus(lambda: _open(spec), spec.describe())
    return _open(spec)


def _open(spec: BusSpec) -> can.BusABC:
    target = spec.channel
    if spec.interface == "remote":
        target = bus_token.with_token(spec.channel, bus_token.read_token())
    try:
        return can.Bus(interface=spec.interface, channel=target, **dict(spec.options))
    except AssertionError as exc:  # python-can-remote's way of saying "not a 101 answer"
        raise BusUnavailable(
            f"the bus server refused to connect ({spec.describe()}): it needs the bus token,"
            f" from ${bus_token.TOKEN_ENV} or {bus_token.token_file()}"
        ) from exc
    except Exception as exc:  # python-can raises many kinds; wrap them once, here.
        raise BusUnavailable(f"cannot open CAN bus ({spec.describe()}): {exc}") from exc
