"""E2E protection: the CRC against an independent oracle, corruption, sequences, replays."""

import itertools

import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import event, given, settings
from hypothesis import strategies as st

from protocol.codec import Codec
from protocol.e2e import E2EReceiver, Verdict, crc8, protect

from .protocol_oracles import bitwise_crc8_autosar

CODEC = Codec()
MESSAGES = {m.name: m for m in CODEC.db.messages}
COUNTER_MODULO = 16  # 4-bit alive counter

MAX_DELTA = 3
RESYNC_S = 1.0
# Frame spacing well inside the resync window, and a silence well beyond it.
TICK_S = 0.01
LONG_SILENCE_S = 1000 * RESYNC_S

# CRC-8/AUTOSAR check value (catalogue of parametrised CRCs: CRC-8/AUTOSAR, check=0xDF).
CHECK_INPUT = b"123456789"
CHECK_VALUE = 0xDF
# AUTOSAR SWS CRC Library, CRC8H2F test vectors.
AUTOSAR_VECTORS = {
    "00000000": 0x12,
    "F20183": 0xC2,
    "0FAA0055": 0xC6,
    "00FF5511": 0x77,
    "332255AABBCCDDEEFF": 0x11,
    "926B55": 0x33,
    "FFFFFFFF": 0x6C,
}

# Non-trivial payloads of every command frame (senders == ["Backend"]).
COMMAND_VALUES = {
    "UW3_EStop": {"Source": 2},
    "UW3_ControlRequest": {"Request": 4, "Mode": 1},
    "UW3_JointVelCmd_A": {"J1_VelCmd": 0.1234, "J2_VelCmd": -0.2, "J3_VelCmd": 0.0007},
    "UW3_JointVelCmd_B": {
        "JawCmd": 1,
        "ToolCmd": 2,
        "J4_VelCmd": -0.3,
        "J5_VelCmd": 0.4111,
        "J6_VelCmd": -1.0,
    },
}
COMMANDS = sorted(m.name for m in CODEC.db.messages if m.senders == ["Backend"])
CYCLIC_CMD = "UW3_JointVelCmd_A"
EVENT_CMD = "UW3_ControlRequest"
MAX_FLIPPED_BITS = 3

SETTINGS = settings(max_examples=100, deadline=None)


def data_id(name):
    return int(MESSAGES[name].dbc.attributes["E2EDataID"].value)


def frame(name, counter, values=None):
    msg = CODEC.encode(name, values or COMMAND_VALUES[name], counter)
    return msg.arbitration_id, bytes(msg.data)


def receiver():
    return E2EReceiver(CODEC.protected_messages(), max_delta=MAX_DELTA, resync_s=RESYNC_S)


def vel_cmd(name, k):
    """The k-th genuine frame of a velocity command stream: payload varies with k."""
    values = dict(COMMAND_VALUES[name])
    first = next(s for s in values if s.endswith("VelCmd"))
    values[first] = (k % 2000) * 1e-4
    return frame(name, k % COUNTER_MODULO, values)


# -- (a) the CRC ------------------------------------------------------------------------------


def test_oracle_gives_the_published_check_value():
    assert bitwise_crc8_autosar(CHECK_INPUT) == CHECK_VALUE


@pytest.mark.parametrize(("hex_data", "expected"), AUTOSAR_VECTORS.items())
def test_oracle_matches_autosar_vectors(hex_data, expected):
    assert bitwise_crc8_autosar(bytes.fromhex(hex_data)) == expected


@SETTINGS
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_crc8_is_crc8_autosar_over_bytes_1_on_then_data_id(payload, data_id):
    assert crc8(payload, data_id) == bitwise_crc8_autosar(payload[1:] + bytes([data_id]))


@SETTINGS
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_crc8_ignores_byte_0(payload, data_id):
    other = bytes([payload[0] ^ 0xFF]) + payload[1:]
    assert crc8(payload, data_id) == crc8(other, data_id)


@SETTINGS
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_crc8_is_cantools_profile_2_crc(payload, data_id):
    assert crc8(payload, data_id) == compute_profile2_crc(payload, data_id)


@pytest.mark.parametrize("payload", [b"", b"\x01"])
def test_crc8_needs_two_bytes(payload):
    with pytest.raises(ValueError):
        crc8(payload, 1)


@SETTINGS
@given(
    payload=st.binary(min_size=2, max_size=8),
    data_id=st.integers(0, 255),
    counter=st.integers(0, 100),
)
def test_protect_writes_counter_nibble_then_crc(payload, data_id, counter):
    out = protect(payload, data_id, counter)
    assert len(out) == len(payload)
    assert out[1] & 0x0F == counter % COUNTER_MODULO
    assert out[1] & 0xF0 == payload[1] & 0xF0
    assert out[2:] == payload[2:]
    assert out[0] == bitwise_crc8_autosar(out[1:] + bytes([data_id]))


def test_protected_messages_describe_the_dbc():
    specs = CODEC.protected_messages()
    assert set(specs) == {m.frame_id for m in CODEC.db.messages}
    for m in CODEC.db.messages:
        spec = specs[m.frame_id]
        assert (spec.name, spec.length, spec.data_id) == (m.name, m.length, data_id(m.name))
        assert spec.cyclic == (m.dbc.attributes.get("GenMsgCycleTime") is not None)


# -- (b) corruption, length, unknown IDs ----------------------------------------------------


def bit_flips(data, max_bits):
    """Every copy of data with 1 .. max_bits of its bits inverted."""
    n_bits = 8 * len(data)
    word = int.from_bytes(data, "big")
    for k in range(1, max_bits + 1):
        for positions in itertools.combinations(range(n_bits), k):
            mask = 0
            for p in positions:
                mask |= 1 << p
            yield (word ^ mask).to_bytes(len(data), "big")


def n_choose(n, k):
    return len(list(itertools.combinations(range(n), k)))


@pytest.mark.parametrize("name", COMMANDS)
def test_every_1_2_3_bit_corruption_is_rejected(name):
    assert set(COMMANDS) == set(COMMAND_VALUES)
    counter = 7
    frame_id, previous = frame(name, counter - 1)
    _, genuine = frame(name, counter)
    rx = receiver()
    assert rx.check(frame_id, previous, 0.0) is Verdict.OK

    verdicts = {}
    n_cases = 0
    for corrupted in bit_flips(genuine, MAX_FLIPPED_BITS):
        verdict = rx.check(frame_id, corrupted, TICK_S)
        assert not verdict.accepted, corrupted.hex()
        verdicts[verdict] = verdicts.get(verdict, 0) + 1
        n_cases += 1

    n_bits = 8 * len(genuine)
    assert n_cases == sum(n_choose(n_bits, k) for k in range(1, MAX_FLIPPED_BITS + 1))
    # CRC-8 0x2F has Hamming distance 4 far beyond 72 bits: every such error is a CRC error.
    assert verdicts == {Verdict.CRC: n_cases}
    # Rejected frames left the sequence alone: the genuine frame is the next in sequence.
    assert rx.check(frame_id, genuine, 2 * TICK_S) is Verdict.OK
    assert rx.counts[Verdict.OK] == 2
    assert rx.counts[Verdict.CRC] == n_cases


SAME_LENGTH_PEERS = sorted(
    m.name
    for m in CODEC.db.messages
    if any(o.length == m.length and o is not m for o in CODEC.db.messages)
)


@pytest.mark.parametrize("name", SAME_LENGTH_PEERS)
def test_masqueraded_frame_under_another_id_is_a_crc_error(name):
    # The data ID is in the CRC: a frame sent under the ID of another message of the
    # same length (e.g. a wrong DBC on one side) never passes.
    msg = CODEC.encode(name, mid_values(name), 3)
    frame_id, data = msg.arbitration_id, bytes(msg.data)
    others = [m for m in CODEC.db.messages if m.length == len(data) and m.frame_id != frame_id]
    assert others
    for other in others:
        assert receiver().check(other.frame_id, data, 0.0) is Verdict.CRC, other.name


def mid_values(name):
    return {
        s.name: (s.minimum + s.maximum) / 2 if s.scale != 1 else int(s.minimum)
        for s in MESSAGES[name].signals
        if s.name not in ("CRC", "AliveCounter")
    }


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_wrong_length_is_rejected(name):
    msg = CODEC.encode(name, mid_values(name), 1)
    data = bytes(msg.data)
    rx = receiver()
    for wrong in (data + b"\x00", data[:-1], b""):
        assert rx.check(msg.arbitration_id, wrong, 0.0) is Verdict.LENGTH
    assert rx.counts[Verdict.LENGTH] == 3
    assert rx.check(msg.arbitration_id, data, 0.0) is Verdict.OK


KNOWN_IDS = {m.frame_id for m in CODEC.db.messages}


@SETTINGS
@given(
    frame_id=st.integers(0, 0x7FF).filter(lambda i: i not in KNOWN_IDS),
    data=st.binary(min_size=0, max_size=8),
)
def test_unknown_id_is_rejected(frame_id, data):
    rx = receiver()
    assert rx.check(frame_id, data, 0.0) is Verdict.UNKNOWN_ID
    assert rx.counts[Verdict.UNKNOWN_ID] == 1


def test_verdict_accepted_only_for_ok_and_lost():
    assert {v for v in Verdict if v.accepted} == {Verdict.OK, Verdict.LOST}


# -- (c) sequences ----------------------------------------------------------------------------


@pytest.mark.parametrize("counter", range(COUNTER_MODULO))
def test_first_frame_starts_the_sequence(counter):
    assert receiver().check(*frame(CYCLIC_CMD, counter), 0.0) is Verdict.OK


def test_counter_wraps_from_15_to_0():
    rx = receiver()
    assert rx.check(*frame(CYCLIC_CMD, 15), 0.0) is Verdict.OK
    assert rx.check(*frame(CYCLIC_CMD, 0), TICK_S) is Verdict.OK


@pytest.mark.parametrize("name", COMMANDS)
def test_repeated_counter_is_rejected(name):
    rx = receiver()
    frame_id, data = frame(name, 5)
    assert rx.check(frame_id, data, 0.0) is Verdict.OK
    verdict = rx.check(frame_id, data, TICK_S)
    assert verdict is Verdict.REPEATED
    assert not verdict.accepted


@pytest.mark.parametrize("delta", range(MAX_DELTA + 1, COUNTER_MODULO))
def test_rejected_frames_leave_the_reference_where_it_was(delta):
    rx = receiver()
    assert rx.check(*frame(CYCLIC_CMD, 3), 0.0) is Verdict.OK
    assert rx.check(*frame(CYCLIC_CMD, 3 + delta), TICK_S) is Verdict.SEQUENCE
    # The sequence still continues from counter 3, not from the rejected one.
    assert rx.check(*frame(CYCLIC_CMD, 4), 2 * TICK_S) is Verdict.OK


@pytest.mark.parametrize("restart_at", range(COUNTER_MODULO))
def test_a_restarted_sender_is_accepted_within_sixteen_frames(restart_at):
    rx = receiver()
    for k in range(restart_at + 1):
        assert rx.check(*frame(CYCLIC_CMD, k), k * TICK_S).accepted
    verdicts = [rx.check(*frame(CYCLIC_CMD, k), (restart_at + 1 + k) * TICK_S) for k in range(32)]
    first = next(i for i, v in enumerate(verdicts) if v.accepted)
    assert first < COUNTER_MODULO
    assert all(v.accepted for v in verdicts[first:]), "once back in step it stays in step"


def test_sequences_are_per_id():
    rx = receiver()
    assert rx.check(*frame("UW3_JointVelCmd_A", 4), 0.0) is Verdict.OK
    assert rx.check(*frame("UW3_JointVelCmd_B", 4), 0.0) is Verdict.OK
    assert rx.check(*frame("UW3_JointVelCmd_A", 5), TICK_S) is Verdict.OK
    assert rx.check(*frame("UW3_JointVelCmd_B", 5), TICK_S) is Verdict.OK


@pytest.mark.parametrize("counter", [5, 6, 9, 12])
def test_cyclic_id_starts_a_new_sequence_after_silence(counter):
    rx = receiver()
    assert rx.check(*frame(CYCLIC_CMD, 5), 0.0) is Verdict.OK
    assert rx.check(*frame(CYCLIC_CMD, counter), RESYNC_S + TICK_S) is Verdict.OK


def test_cyclic_id_within_the_resync_window_keeps_its_sequence():
    rx = receiver()
    assert rx.check(*frame(CYCLIC_CMD, 5), 0.0) is Verdict.OK
    assert rx.check(*frame(CYCLIC_CMD, 12), RESYNC_S - TICK_S) is Verdict.SEQUENCE


@pytest.mark.parametrize("replayed", range(6))
def test_event_id_never_resyncs_by_time(replayed):
    # Genuine requests 0..5, then a long silence, then a replay of one of them.
    rx = receiver()
    genuine = [frame(EVENT_CMD, k) for k in range(6)]
    for k, f in enumerate(genuine):
        assert rx.check(*f, k * TICK_S) is Verdict.OK
    assert not rx.check(*genuine[replayed], LONG_SILENCE_S).accepted


def test_reset_forgets_every_sequence():
    rx = receiver()
    genuine = frame(EVENT_CMD, 5)
    assert rx.check(*genuine, 0.0) is Verdict.OK
    rx.reset()
    assert rx.check(*genuine, TICK_S) is Verdict.OK


# -- replays ---------------------------------------------------------------------------------

STREAMS = ("UW3_JointVelCmd_A", "UW3_JointVelCmd_B")
# A 4-bit counter cannot tell a frame 13..15 frames old from one 1..3 frames ahead.
ALIASING_AGE = COUNTER_MODULO - MAX_DELTA

# Mostly genuine frames, so that streams grow old enough to reach the aliasing age.
KINDS = ("genuine", "genuine", "genuine", "replay")
operations = st.lists(
    st.tuples(st.sampled_from(KINDS), st.sampled_from(STREAMS), st.integers(0, 1000)),
    min_size=30,
    max_size=80,
)


@settings(max_examples=150, deadline=None)
@given(ops=operations)
def test_replays_are_accepted_only_when_their_counter_aliases_a_coming_frame(ops):
    """Genuine frames interleaved with exact copies of earlier genuine frames.

    A replay is rejected unless its counter happens to lie 1 .. 3 ahead of the last
    accepted frame of its ID (a frame 13 .. 15 frames old, mod 16); a rejected frame
    never moves the sequence, so after a replay the genuine stream goes on unharmed.
    """
    rx = receiver()
    sent = {name: [] for name in STREAMS}  # genuine frames so far, per ID
    last_accepted: dict[str, int] = {}
    tally = dict.fromkeys(Verdict, 0)
    for step, (kind, name, pick) in enumerate(ops):
        now = step * TICK_S
        if kind == "genuine":
            index = len(sent[name])
            sent[name].append(vel_cmd(name, index))
        elif not sent[name]:
            continue
        else:
            index = pick % len(sent[name])
        counter = index % COUNTER_MODULO
        verdict = rx.check(*sent[name][index], now)
        if name in last_accepted:
            ahead = (counter - last_accepted[name]) % COUNTER_MODULO
            assert verdict.accepted == (1 <= ahead <= MAX_DELTA), (kind, ahead, verdict)
            if kind == "replay":
                event(f"replay accepted={verdict.accepted}")
        if verdict.accepted:
            last_accepted[name] = counter
        tally[verdict] += 1
    assert rx.counts == tally


def test_replay_13_to_15_frames_old_aliases_a_coming_counter():
    # The limit of a 4-bit counter: frame k - 14 carries the counter of frame k + 2.
    rx = receiver()
    genuine = [vel_cmd(CYCLIC_CMD, k) for k in range(16)]
    for k, f in enumerate(genuine):
        assert rx.check(*f, k * TICK_S) is Verdict.OK
    assert rx.check(*genuine[1], 16 * TICK_S) is Verdict.LOST


def test_back_to_back_replays_are_not_accepted():
    rx = receiver()
    genuine = [vel_cmd(CYCLIC_CMD, k) for k in range(6)]
    for k, f in enumerate(genuine):
        assert rx.check(*f, k * TICK_S) is Verdict.OK
    assert rx.check(*genuine[2], 6 * TICK_S) is Verdict.SEQUENCE
    assert not rx.check(*genuine[3], 7 * TICK_S).accepted


@settings(max_examples=100, deadline=None)
@given(
    events=st.lists(
        st.one_of(
            st.tuples(st.just("frame"), st.sampled_from(COMMANDS), st.integers(0, 15)),
            st.tuples(st.just("corrupt"), st.sampled_from(COMMANDS), st.integers(0, 63)),
            st.tuples(st.just("truncate"), st.sampled_from(COMMANDS), st.just(0)),
            st.tuples(st.just("unknown"), st.just(None), st.integers(0x7F0, 0x7FF)),
        ),
        max_size=60,
    ),
    gaps=st.lists(st.floats(0.0, 3 * RESYNC_S), min_size=60, max_size=60),
)
def test_counts_match_the_verdicts_returned(events, gaps):
    rx = receiver()
    assert all(n == 0 for n in rx.counts.values())
    tally = dict.fromkeys(Verdict, 0)
    now = 0.0
    for (kind, name, arg), gap in zip(events, gaps, strict=False):
        now += gap
        if kind == "unknown":
            frame_id, data = arg, b"\x00" * 8
        else:
            frame_id, data = frame(name, arg if kind == "frame" else 1)
            if kind == "corrupt":
                bit = arg % (8 * len(data))
                data = (int.from_bytes(data, "big") ^ (1 << bit)).to_bytes(len(data), "big")
            elif kind == "truncate":
                data = data[:-1]
        verdict = rx.check(frame_id, data, now)
        expected_kind = {"corrupt": Verdict.CRC, "truncate": Verdict.LENGTH}
        if kind in expected_kind:
            assert verdict is expected_kind[kind]
        if kind == "unknown":
            assert verdict is Verdict.UNKNOWN_ID
        tally[verdict] += 1
    assert rx.counts == tally


# -- supervision of the cyclic streams -------------------------------------------------------

WINDOW, MAX_WINDOW_ERRORS = 10, 2


def supervised():
    return E2EReceiver(CODEC.protected_messages(), MAX_DELTA, RESYNC_S, WINDOW, MAX_WINDOW_ERRORS)


def test_a_single_repeat_or_late_frame_does_not_break_the_stream():
    rx = supervised()
    frame_id = MESSAGES[CYCLIC_CMD].frame_id
    for k in range(40):
        assert rx.check(*vel_cmd(CYCLIC_CMD, k), k * TICK_S).accepted
        if k % WINDOW == 5:  # one repeat in every window's worth of frames
            assert rx.check(*vel_cmd(CYCLIC_CMD, k), k * TICK_S) is Verdict.REPEATED
        assert not rx.stream_broken(frame_id)


@pytest.mark.parametrize("lead", [0, 1, 2, 3, 8, 14])
def test_a_second_sender_breaks_the_stream_once_the_window_holds_too_many_errors(lead):
    """Live frames and a second sender's, interleaved; the second sender's counters run
    ``lead`` ahead of the live ones. Broken exactly when more than MAX_WINDOW_ERRORS of
    the last WINDOW verdicts were rejections."""
    rx = supervised()
    frame_id = MESSAGES[CYCLIC_CMD].frame_id
    verdicts = []
    for k in range(30):
        for counter in (k, k + 1 + lead):
            verdicts.append(rx.check(*vel_cmd(CYCLIC_CMD, counter), k * TICK_S))
            recent_errors = sum(not v.accepted for v in verdicts[-WINDOW:])
            assert rx.stream_broken(frame_id) == (recent_errors > MAX_WINDOW_ERRORS)
    assert rx.stream_broken(frame_id), verdicts


def test_event_ids_are_not_supervised():
    rx = supervised()
    frame_id = MESSAGES[EVENT_CMD].frame_id
    for k in range(WINDOW):
        rx.check(*frame(EVENT_CMD, 0), k * TICK_S)  # all repeats after the first
    assert rx.counts[Verdict.REPEATED] == WINDOW - 1
    assert not rx.stream_broken(frame_id)


def test_restarting_the_streams_clears_their_windows_and_sequences_not_the_events():
    rx = supervised()
    frame_id = MESSAGES[CYCLIC_CMD].frame_id
    assert rx.check(*vel_cmd(CYCLIC_CMD, 0), 0.0).accepted
    assert rx.check(*frame(EVENT_CMD, 3), 0.0).accepted
    for _ in range(MAX_WINDOW_ERRORS + 1):
        assert rx.check(*vel_cmd(CYCLIC_CMD, 0), TICK_S) is Verdict.REPEATED
    assert rx.stream_broken(frame_id)
    rx.restart_streams()
    assert not rx.stream_broken(frame_id)
    assert rx.check(*vel_cmd(CYCLIC_CMD, 9), 2 * TICK_S) is Verdict.OK  # starts afresh
    assert rx.check(*frame(EVENT_CMD, 3), 2 * TICK_S) is Verdict.REPEATED
