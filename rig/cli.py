"""The `uw3hil` command: one entry point, one subcommand per program of the rig."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from typing import NoReturn

from protocol.errors import ProtocolError

# subcommand -> (module with add_arguments/run, one-line help)
COMMANDS = {
    "sim": ("rig.sim", "start the whole rig (bus server where needed, emulator) until Ctrl-C"),
    "bus": ("rig.bus_server", "run the loopback CAN bus server (python-can-remote)"),
    "emulator": ("emulator.app", "run the emulated UW3 controller on a CAN bus"),
    "backend": ("backend.cli", "run the backend's control loop on a CAN bus"),
    "assist": ("backend.assist_cli", "estimate from six taps, plan, check and go, once"),
    "can": ("rig.can_tools", "frame table, log decoding, live monitor, recording"),
    "calibrate": (
        "rig.calibrate.cli",
        "calibrate both cameras from a ChArUco board (and hand-eye)",
    ),
    "study": ("rig.study", "reproduce the paper's studies on this rig (estimation: Table 1)"),
    "bench": ("rig.bench.cli", "measure the rig's timing figures on real processes"),
    "run": ("rig.run_cli", "run a scripted HIL scenario (the cable gripping task) and report"),
    "replay": ("rig.replay", "play a recorded CAN log back onto a bus with its original timing"),
    "trials": ("rig.trials_cli", "trial records: Table 3 and box plots of step times by mode"),
    "faults": ("rig.faults_cli", "run the fault suite: each fault, its safe reaction, measured"),
    "audit": ("backend.audit_cli", "the audit log: verify its hash chain, apply retention"),
    "token": ("backend.token_cli", "a new API token and its hashed entry for the tokens file"),
}
# Started by `uw3hil backend`, not listed: the backend's two processes on their own.
HIDDEN = {
    "backend-loop": ("backend.loop.process", "the backend's control loop process"),
    "backend-station": ("backend.loop.station_process", "the backend's operator station"),
}


class Parser(argparse.ArgumentParser):
    """Usage errors in one line, like every other error of the command."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser; with ``only``, just that subcommand's options are loaded, so a
    program starts without importing every other one (the backend pulls in OpenCV)."""
    parser = Parser(
        prog="uw3hil",
        description="CAN-bus HIL emulator and operator backend for the UW3 manipulator.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-q", "--quiet", action="store_true", help="log warnings only")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in (COMMANDS | HIDDEN).items():
        listed = {"help": help_text} if name in COMMANDS else {}
        command = sub.add_parser(name, description=help_text, **listed)
        command.set_defaults(module=module)
        if only in (None, name):
            importlib.import_module(module).add_arguments(command)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS or command in HIDDEN else None)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    # A line per HTTP request drowns what the command itself says (the bench and the
    # runner poll the API many times a second); their failures still come through.
    logging.getLogger("httpx").setLevel(logging.WARNING)
    try:
        return importlib.import_module(args.module).run(args)
    except KeyboardInterrupt:
        return 130
    except (ProtocolError, ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"uw3hil {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
