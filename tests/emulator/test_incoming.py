"""The node's frame decoder against the codec it stands in for, value for value."""

from __future__ import annotations

import can
import numpy as np
import pytest

from emulator.incoming import FrameDecoder
from protocol.codec import Codec

from .test_outgoing import random_signals

CODEC = Codec()
MESSAGES = CODEC.db.messages
COMMANDS = [m for m in MESSAGES if m.senders == ["Backend"]]


def _frame(message, data: bytes) -> can.Message:
    return can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=data)


def _same(fast, slow) -> None:
    assert (fast.name, fast.counter, fast.timestamp) == (slow.name, slow.counter, slow.timestamp)
    assert list(fast.signals.items()) == list(slow.signals.items())
    assert [type(v) for v in fast.signals.values()] == [type(v) for v in slow.signals.values()]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_random_payloads_decode_and_range_check_as_the_codecs(message):
    """Any bytes at all: most put some signal far out of its range, some do not."""
    rng = np.random.default_rng(message.frame_id)
    decoder = FrameDecoder(CODEC)
    for _ in range(300):
        msg = _frame(message, rng.integers(0, 256, message.length, dtype=np.uint8).tobytes())
        fast, slow = decoder.decode(msg), CODEC.decode(msg)
        _same(fast, slow)
        assert decoder.out_of_range(fast) == CODEC.out_of_range(slow)


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_encoded_frames_decode_as_the_codecs_and_are_in_range(message):
    rng = np.random.default_rng(len(message.name))
    decoder = FrameDecoder(CODEC)
    for counter in range(100):
        msg = CODEC.encode(message.name, random_signals(message, rng), counter)
        frame = decoder.decode(msg)
        _same(frame, CODEC.decode(msg))
        assert decoder.out_of_range(frame) is None


@pytest.mark.parametrize("message", COMMANDS, ids=lambda m: m.name)
def test_values_at_and_just_past_the_slack_are_judged_as_the_codec_does(message):
    """Raw values around each signal's limits, where the half-step slack decides."""
    decoder = FrameDecoder(CODEC)
    for signal in message.signals:
        if signal.minimum is None or signal.maximum is None:
            continue
        for limit in (signal.minimum, signal.maximum):
            centre = round((limit - signal.offset) / signal.scale)
            for raw in range(centre - 2, centre + 3):
                bits = raw & ((1 << signal.length) - 1)
                msg = _frame(message, (bits << signal.start).to_bytes(message.length, "little"))
                fast, slow = decoder.decode(msg), CODEC.decode(msg)
                _same(fast, slow)
                assert decoder.out_of_range(fast) == CODEC.out_of_range(slow)
