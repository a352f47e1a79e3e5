"""The frame table and bus-load budget, generated from the DBC (never written by hand)."""

from __future__ import annotations

from cantools.database.can import Database, Message

from .codec import E2E_SIGNALS, cycle_time_of, data_id_of, load_database

BITRATE = 1_000_000


def worst_case_bits(length: int) -> int:
    """Bits on the wire of a classic 11-bit-ID frame with worst-case bit stuffing
    (Davis et al., 2007), interframe space included."""
    return 47 + 8 * length + (34 + 8 * length - 1) // 4


def _signal_summary(message: Message) -> str:
    """Each signal as ``name start+length [min, max] unit ×scale`` or with its value table."""
    parts = []
    for s in message.signals:
        if s.name in E2E_SIGNALS:
            continue
        where = f"{s.name} {s.start}+{s.length}{'s' if s.is_signed else ''}"
        if s.choices:
            values = ", ".join(f"{int(k)} {v}" for k, v in s.choices.items())
            parts.append(f"{where} {{{values}}}")
        elif s.length == 1:
            parts.append(f"{where} flag")
        else:
            unit = f" {s.unit}" if s.unit else ""
            offset = f" {s.offset:+g}" if s.offset else ""
            parts.append(f"{where} [{s.minimum:g}, {s.maximum:g}]{unit} ×{s.scale:g}{offset}")
    return "; ".join(parts)


SIGNALS_HEADER = "Signals: name start+length(s = signed) [min, max] unit ×scale +offset"


def frame_rows(db: Database | None = None) -> list[dict[str, str]]:
    db = db or load_database()
    rows = []
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        cycle = cycle_time_of(m)
        rows.append(
            {
                "ID": f"0x{m.frame_id:03X}",
                "Message": m.name,
                "DLC": str(m.length),
                "Cycle": f"{cycle} ms" if cycle else "event",
                "Sender": ", ".join(m.senders),
                "E2E data ID": f"0x{data_id_of(m):02X}",
                SIGNALS_HEADER: _signal_summary(m),
            }
        )
    return rows


def markdown_table(db: Database | None = None) -> str:
    rows = frame_rows(db)
    headers = list(rows[0])
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(r[h] for h in headers) + " |" for r in rows]
    return "\n".join(lines)


def text_table(db: Database | None = None) -> str:
    rows = frame_rows(db)
    keys = ["ID", "Message", "DLC", "Cycle", "Sender", "E2E data ID"]
    widths = {k: max(len(k), *(len(r[k]) for r in rows)) for k in keys}
    lines = ["  ".join(k.ljust(widths[k]) for k in keys)]
    lines += ["  ".join(r[k].ljust(widths[k]) for k in keys) for r in rows]
    return "\n".join(lines)


def bus_load(
    command_period_s: float, feedback_period_s: float, db: Database | None = None
) -> float:
    """Worst-case bus load (0..1) with the command frames at ``command_period_s`` and the
    controller's fast cyclic frames at ``feedback_period_s``; slow frames at their DBC
    cycle; the status frame's extra on-change sends and event frames are not counted."""
    db = db or load_database()
    bits_per_s = 0.0
    for m in db.messages:
        cycle = cycle_time_of(m)
        if cycle is None:
            continue
        if m.senders == ["Backend"]:
            period = command_period_s
        elif cycle <= 10:
            period = feedback_period_s
        else:
            period = cycle / 1000
        bits_per_s += worst_case_bits(m.length) / period
    return bits_per_s / BITRATE


def load_summary() -> str:
    cases = [
        ("100 Hz commands, 100 Hz feedback (default)", 0.01, 0.01),
        ("500 Hz commands, 100 Hz feedback", 0.002, 0.01),
        ("500 Hz commands, 200 Hz feedback (highest supported)", 0.002, 0.005),
    ]
    lines = ["| Loop | Worst-case bus load at 1 Mbit/s |", "|---|---|"]
    lines += [f"| {label} | {bus_load(c, f) * 100:.1f} % |" for label, c, f in cases]
    return "\n".join(lines)


BEGIN = "<!-- frame-table:begin -->"
END = "<!-- frame-table:end -->"


def generated_section() -> str:
    return f"{BEGIN}\n{markdown_table()}\n\n{load_summary()}\n{END}"


def with_table(readme: str) -> str:
    """``readme`` with its generated section replaced by the DBC's current table."""
    head, _, rest = readme.partition(BEGIN)
    _, _, tail = rest.partition(END)
    return head + generated_section() + tail
