"""Command-line options shared by every program that opens a bus or reads the rig config."""

from __future__ import annotations

import argparse
from typing import Any

import can

from .bus import open_bus, resolve


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "CAN bus", "unset options fall back to python-can's config (CAN_INTERFACE, ~/.canrc)"
    )
    group.add_argument("-i", "--interface", help="python-can interface: remote, socketcan, virtual")
    group.add_argument(
        "-c", "--channel", help="channel: ws://127.0.0.1:54701/ (remote), vcan0 (socketcan)"
    )


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", metavar="TOML", help="rig configuration (default: $UW3HIL_CONFIG or built-in)"
    )


def bus_from_args(args: argparse.Namespace, **options: Any) -> can.BusABC:
    """The bus the arguments name, for a program: reconnected if its link breaks.
    ``options`` go to python-can (``can_filters``, say)."""
    return open_bus(args.interface, args.channel, reconnect=True, **options)


def describe_bus(args: argparse.Namespace) -> str:
    return resolve(args.interface, args.channel).describe()
