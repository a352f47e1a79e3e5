"""The node's frame encoder against the codec it stands in for, byte for byte."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulator.outgoing import FrameEncoder
from protocol.codec import E2E_SIGNALS, Codec
from protocol.errors import EncodeError

CODEC = Codec()
CONTROLLER_FRAMES = [m for m in CODEC.db.messages if m.senders == ["UW3Controller"]]


def random_signals(message, rng: np.random.Generator) -> dict[str, float]:
    values = {}
    for s in message.signals:
        if s.name in E2E_SIGNALS:
            continue
        low = s.minimum if s.minimum is not None else -10.0
        high = s.maximum if s.maximum is not None else 10.0
        if s.is_float or s.scale != 1 or s.offset != 0:
            values[s.name] = float(rng.uniform(low, high))
        else:
            values[s.name] = int(rng.integers(int(low), int(high) + 1))
    return values


@pytest.mark.parametrize("message", CONTROLLER_FRAMES, ids=lambda m: m.name)
def test_frames_equal_the_codecs_whether_signals_change_or_repeat(message):
    rng = np.random.default_rng(len(message.name))
    encoder = FrameEncoder(CODEC)
    signals = random_signals(message, rng)
    for counter in range(40):
        if counter % 3 == 0:  # some repeat (the cached packing), some change
            signals = random_signals(message, rng)
        fast = encoder.encode(message.name, signals, counter)
        slow = CODEC.encode(message.name, signals, counter)
        assert (fast.arbitration_id, bytes(fast.data)) == (slow.arbitration_id, bytes(slow.data))
        assert fast.is_extended_id is False


@pytest.mark.parametrize("message", CONTROLLER_FRAMES, ids=lambda m: m.name)
def test_frames_at_the_dbc_limits_equal_the_codecs(message):
    """Every signal at its minimum, then at its maximum (the signed ones' sign bits)."""
    encoder = FrameEncoder(CODEC)
    for limit in ("minimum", "maximum"):
        signals = {s.name: getattr(s, limit) for s in message.signals if s.name not in E2E_SIGNALS}
        fast = encoder.encode(message.name, signals, 7)
        assert bytes(fast.data) == bytes(CODEC.encode(message.name, signals, 7).data)


def test_bad_values_raise_as_the_codec_does():
    encoder = FrameEncoder(CODEC)
    message = CODEC.message("UW3_JointVel_A")
    good = random_signals(message, np.random.default_rng(1))
    name = next(iter(good))
    for bad in (1e6, math.nan, "fast"):
        with pytest.raises(EncodeError, match=name):
            encoder.encode(message.name, {**good, name: bad}, 0)
    with pytest.raises(EncodeError, match="missing"):
        encoder.encode(message.name, {k: v for k, v in good.items() if k != name}, 0)
    with pytest.raises(EncodeError, match="unknown message"):
        encoder.encode("UW3_Nothing", good, 0)
