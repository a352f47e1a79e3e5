"""Independent oracles for the protocol tests: nothing here calls the code under test."""

import math

CRC8_POLY = 0x2F
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF

# raw * scale + offset carries float noise (2618 * 0.0001 = 0.26180000000000003): a raw value
# counts as inside a DBC limit when it is within this fraction of one step of it.
LIMIT_FLOAT_SLACK_STEPS = 1e-6


def bitwise_crc8_autosar(data):
    """CRC-8/AUTOSAR as a plain MSB-first shift register (no tables, no reflection)."""
    crc = CRC8_INIT
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ CRC8_XOROUT


def raw_bounds(signal):
    """The raw integers a DBC signal's bit field can hold."""
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def physical(signal, raw):
    return raw * signal.scale + signal.offset


def raw_range_within_limits(signal):
    """The raw integers of the bit field whose physical value lies in [minimum, maximum]."""
    slack = LIMIT_FLOAT_SLACK_STEPS * abs(signal.scale)
    lo_bits, hi_bits = raw_bounds(signal)
    lo = max(lo_bits, math.floor((signal.minimum - signal.offset) / signal.scale) - 1)
    while physical(signal, lo) < signal.minimum - slack:
        lo += 1
    hi = min(hi_bits, math.ceil((signal.maximum - signal.offset) / signal.scale) + 1)
    while physical(signal, hi) > signal.maximum + slack:
        hi -= 1
    assert lo <= hi, f"{signal.name}: no raw value maps into its DBC range"
    return lo, hi
