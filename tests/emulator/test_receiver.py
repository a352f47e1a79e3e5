"""The node's E2E receiver: what is rejected is counted on the bus and never applied."""

from __future__ import annotations

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from emulator.config import EmulatorConfig
from protocol.client import Transmitter
from protocol.e2e import protect
from protocol.messages import ControllerState, MotionCommand, RxErrorCounts

from .conftest import Harness

ZERO = MotionCommand((0.0,) * 6)


def test_bad_frames_are_counted_in_the_status_frames_and_not_applied(harness):
    h = harness
    h.enable()
    h.run(0.05, ZERO)
    good = h.tx.frames(MotionCommand((0.25, 0, 0, 0, 0, 0)))[0]
    bad_crc = bytearray(good.data)
    bad_crc[3] ^= 0x10
    too_long = bytes(good.data) + b"\x00"
    # A frame with a good CRC and counter whose value breaks the DBC range:
    # raw 30000 is 3 rad/s on J1, beyond its 0.26 rad/s limit.
    over = bytearray(h.tx.frames(ZERO)[0].data)
    over[2:4] = (30000).to_bytes(2, "little", signed=True)
    over = protect(over, 0x21, over[1] & 0xF)
    for frame in (
        can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(bad_crc)),
        can.Message(arbitration_id=0x100, is_extended_id=False, data=too_long),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\x01\x02"),
        can.Message(arbitration_id=0x100, is_extended_id=False, data=over),
    ):
        h.inject(frame)
    q0 = h.q
    h.run(0.3, ZERO)
    assert np.allclose(h.q, q0, atol=1e-12)
    errors = h.client.get(RxErrorCounts)
    assert (errors.crc, errors.length, errors.unknown_id, errors.range) == (1, 1, 1, 1)
    assert h.state == ControllerState.ENABLED


POISON = 0.25  # rad/s on J1: what a wrongly applied frame would demand
MAX_FRESH_AGE = 12  # older replays alias coming counters (4-bit limit, see protocol/e2e.py)

plans = st.lists(
    st.tuples(st.sampled_from(["genuine", "genuine", "replay", "skip"]), st.integers(0, 99)),
    min_size=5,
    max_size=40,
)


@settings(max_examples=40, deadline=None)
@given(plan=plans)
def test_replayed_and_out_of_sequence_frames_are_never_applied(plan):
    """Genuine frames set the demand; exact replays of earlier frames (up to 12 frames
    old) and frames whose counter jumps ahead are rejected and never become the demand,
    and the genuine stream carries on unharmed after them."""
    bus = can.Bus(interface="virtual", channel="replay-property")
    try:
        # The counter rule alone: the stream supervision, which would latch FAULT on so
        # many rejections, is test_stream_supervision's subject.
        config = EmulatorConfig(e2e_window=100, e2e_max_window_errors=99)
        h = Harness(bus, bus, config)
        h.enable()
        genuine: list[tuple[list, float]] = []
        for step, (kind, pick) in enumerate(plan):
            if kind == "genuine" or not genuine:
                speed = 0.001 * (step + 1)
                genuine.append((h.tx.frames(MotionCommand((speed, 0, 0, 0, 0, 0))), speed))
                frames, _ = genuine[-1]
                must_accept = True
            elif kind == "replay":
                age = pick % min(len(genuine), MAX_FRESH_AGE + 1)
                frames, _ = genuine[-1 - age]
                must_accept = False
            else:
                skipper = Transmitter(bus)
                jump = 3 + pick % 9  # counter steps of 4 .. 12: out of sequence
                skipper.counters = {k: (v + jump) % 16 for k, v in h.tx.counters.items()}
                frames = skipper.frames(MotionCommand((POISON, 0, 0, 0, 0, 0)))
                must_accept = False
            verdicts = [h.node.handle(f, h.clock.now) for f in frames]
            h.clock.now += 0.001
            assert all(v.accepted for v in verdicts) == must_accept, (kind, verdicts)
            assert h.node.controller._demand[0] == pytest.approx(genuine[-1][1])
            assert h.node.controller._demand[0] != POISON
    finally:
        bus.shutdown()
