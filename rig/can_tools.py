"""`uw3hil can`: the frame table, decoding of candump logs, a live bus view, recording,
and the loopback bus server failing on purpose (``bus-fault``)."""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from typing import TextIO

import can
from cantools.logreader import Parser

from protocol import PACKAGE_DIR
from protocol.can_errors import decode_error_frame
from protocol.cli_args import add_bus_arguments, bus_from_args
from protocol.codec import Codec
from protocol.e2e import E2EReceiver, Verdict, counter_of
from protocol.errors import ProtocolError
from protocol.table import load_summary, markdown_table, text_table, with_table

from . import bus_faults


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="can_command", required=True, metavar="COMMAND")
    p = sub.add_parser("list", help="the frame table from the DBC")
    p.add_argument("--markdown", action="store_true", help="as a Markdown table with signals")
    p.add_argument(
        "--update-readme",
        action="store_true",
        help="rewrite the generated frame table in protocol/README.md",
    )
    p = sub.add_parser("decode", help="decode a candump log (file or stdin) through the DBC")
    p.add_argument("file", nargs="?", help="log file (candump -l or candump output); - = stdin")
    p = sub.add_parser("monitor", help="live decoded view of a bus")
    add_bus_arguments(p)
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p = sub.add_parser("record", help="record a bus to a log (.log candump, .asc, .blf, ...)")
    p.add_argument("file", help="output file; its suffix picks python-can's writer")
    add_bus_arguments(p)
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p = sub.add_parser(
        "bus-fault",
        help="make the loopback bus server go error-passive or bus-off for a while",
        description="The bus server sends every client the SocketCAN error frames of an"
        " error-passive or bus-off controller (and drops every frame while bus-off), then"
        " those of its recovery. Needs the bus token, as every client of the server.",
    )
    p.add_argument("state", choices=[k.value for k in bus_faults.Kind])
    p.add_argument(
        "--for",
        dest="duration_s",
        type=float,
        default=2.0,
        metavar="S",
        help=f"how long, s (default 2, at most {bus_faults.MAX_DURATION_S:g})",
    )
    p.add_argument("-c", "--channel", help="the bus server (default ws://127.0.0.1:54701/)")


def run(args: argparse.Namespace) -> int:
    return {
        "list": _list,
        "decode": _decode,
        "monitor": _monitor,
        "record": _record,
        "bus-fault": _bus_fault,
    }[args.can_command](args)


def _bus_fault(args: argparse.Namespace) -> int:
    try:
        answer = bus_faults.inject(args.state, args.duration_s, args.channel)
    except (RuntimeError, ProtocolError) as exc:
        print(f"uw3hil can bus-fault: {exc}", file=sys.stderr)
        return 1
    print(f"the bus is {answer['state']} for {answer['duration_s']:g} s")
    return 0


def _list(args: argparse.Namespace) -> int:
    if args.update_readme:
        readme = PACKAGE_DIR / "README.md"
        readme.write_text(with_table(readme.read_text(encoding="utf-8")), encoding="utf-8")
        print(f"updated {readme}")
    elif args.markdown:
        print(markdown_table())
        print()
        print(load_summary())
    else:
        print(text_table())
    return 0


def describe(codec: Codec, frame_id: int, data: bytes, verdict: Verdict) -> str:
    name = codec.name_of(frame_id)
    if name is None:
        return f"0x{frame_id:03X}  unknown id  {data.hex(' ')}"
    head = f"0x{frame_id:03X}  {name}  ctr={counter_of(data) if len(data) > 1 else '-'}"
    if verdict not in (Verdict.OK, Verdict.LOST):
        return f"{head}  REJECTED ({verdict.value})  {data.hex(' ')}"
    message = codec.message(name)
    signals = message.decode(data, decode_choices=True)
    shown = []
    for signal in message.signals:
        if signal.name in ("CRC", "AliveCounter"):
            continue
        value = signals[signal.name]
        unit = f" {signal.unit}" if signal.unit else ""
        shown.append(
            f"{signal.name}={value:.6g}{unit}"
            if isinstance(value, float)
            else f"{signal.name}={value}"
        )
    note = "  (after lost frames)" if verdict == Verdict.LOST else ""
    return f"{head}  " + " ".join(shown) + note


def decode_stream(lines: TextIO, out: TextIO) -> Counter:
    codec = Codec()
    receiver = E2EReceiver(codec.protected_messages())
    verdicts: Counter = Counter()
    for entry in Parser(lines):
        if entry.frame_id is None:
            continue
        stamp = entry.timestamp.timestamp() if hasattr(entry.timestamp, "timestamp") else 0.0
        data = bytes(entry.data)
        verdict = receiver.check(entry.frame_id, data, stamp)
        verdicts[verdict] += 1
        out.write(f"({stamp:.6f})  {describe(codec, entry.frame_id, data, verdict)}\n")
    return verdicts


def _decode(args: argparse.Namespace) -> int:
    if args.file in (None, "-"):
        verdicts = decode_stream(sys.stdin, sys.stdout)
    else:
        with open(args.file, encoding="utf-8") as lines:
            verdicts = decode_stream(lines, sys.stdout)
    summary = ", ".join(f"{v.value}: {n}" for v, n in verdicts.items())
    print(f"# {sum(verdicts.values())} frames ({summary or 'none'})", file=sys.stderr)
    return 0


def _monitor(args: argparse.Namespace) -> int:
    codec = Codec()
    receiver = E2EReceiver(codec.protected_messages())
    latest: dict[int, str] = {}
    counts: Counter = Counter()
    bus = bus_from_args(args)
    tty = sys.stdout.isatty()
    started = last_draw = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - started < args.duration:
            msg = bus.recv(0.1)
            now = time.monotonic()
            if msg is not None and msg.is_error_frame:
                key = 0x20000000 | msg.arbitration_id
                latest[key] = f"ERROR FRAME  {decode_error_frame(msg).describe()}"
                counts[key] += 1
            elif msg is not None:
                verdict = receiver.check(msg.arbitration_id, msg.data, now)
                latest[msg.arbitration_id] = describe(
                    codec, msg.arbitration_id, bytes(msg.data), verdict
                )
                counts[msg.arbitration_id] += 1
            if now - last_draw >= (0.5 if tty else 1.0):
                _draw(latest, counts, now - last_draw, tty)
                counts.clear()
                last_draw = now
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


def _draw(latest: dict[int, str], counts: Counter, span: float, tty: bool) -> None:
    if tty:
        sys.stdout.write("\x1b[H\x1b[2J")
    for frame_id in sorted(latest):
        sys.stdout.write(f"{counts[frame_id] / span:7.1f}/s  {latest[frame_id]}\n")
    sys.stdout.write("\n")
    sys.stdout.flush()


def _record(args: argparse.Namespace) -> int:
    bus = bus_from_args(args)
    logger = can.Logger(args.file)
    started = time.monotonic()
    frames = 0
    try:
        while args.duration is None or time.monotonic() - started < args.duration:
            msg = bus.recv(0.1)
            if msg is not None:
                logger.on_message_received(msg)
                frames += 1
    except KeyboardInterrupt:
        pass
    finally:
        logger.stop()
        bus.shutdown()
    print(f"recorded {frames} frames to {args.file}", file=sys.stderr)
    return 0
