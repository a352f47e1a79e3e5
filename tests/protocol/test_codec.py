"""Codec round trips over every signal of the DBC, strict encoding, typed messages."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.codec import Codec
from protocol.e2e import crc8
from protocol.errors import EncodeError
from protocol.messages import (
    ActuatorState,
    ControllerState,
    ControllerStatus,
    ControlMode,
    ControlRequest,
    EStop,
    EStopSource,
    FaultCode,
    GripperState,
    Heartbeat,
    JointPositions,
    JointVelocities,
    MotionCommand,
    Request,
    RequestResult,
    RxErrorCounts,
    ValveCommand,
)

from .protocol_oracles import physical, raw_bounds, raw_range_within_limits

CODEC = Codec()
MESSAGES = {m.name: m for m in CODEC.db.messages}
E2E_SIGNAL_NAMES = {"CRC", "AliveCounter"}
COUNTER_MODULO = 16  # a 4-bit alive counter (DBC: AliveCounter 8|4)

# Rounding to the nearest raw step loses at most half a step ...
ROUND_TRIP_TOLERANCE_STEPS = 0.5
# ... plus float noise in raw * scale + offset.
FLOAT_NOISE = 1e-12
# Out-of-range probes: one full step beyond a limit is beyond the codec's half-step slack.
OUT_OF_RANGE_STEPS = 1.0

SETTINGS = settings(max_examples=60, deadline=None)


def payload_signals(message):
    return [s for s in message.signals if s.name not in E2E_SIGNAL_NAMES]


def tolerance(signal):
    return ROUND_TRIP_TOLERANCE_STEPS * abs(signal.scale) + FLOAT_NOISE


def is_integer_signal(signal):
    return signal.scale == 1 and signal.offset == 0


def value_of(signal, raw):
    return raw if is_integer_signal(signal) else physical(signal, raw)


def signal_values(message):
    """Hypothesis strategy: a value for every payload signal, drawn as a raw integer."""
    return st.fixed_dictionaries(
        {
            s.name: st.integers(*raw_range_within_limits(s)).map(lambda raw, s=s: value_of(s, raw))
            for s in payload_signals(message)
        }
    )


def mid_values(message):
    """A valid value for every payload signal (the middle of its raw range)."""
    return {
        s.name: value_of(s, sum(raw_range_within_limits(s)) // 2) for s in payload_signals(message)
    }


def data_id(message):
    return int(message.dbc.attributes["E2EDataID"].value)


def check_round_trip(message, values, counter, crc8_oracle):
    msg = CODEC.encode(message.name, values, counter)
    assert msg.arbitration_id == message.frame_id
    assert not msg.is_extended_id
    assert len(msg.data) == message.length
    frame = CODEC.decode(msg)
    assert frame.name == message.name
    assert frame.counter == counter % COUNTER_MODULO
    assert msg.data[1] & 0x0F == counter % COUNTER_MODULO
    assert set(frame.signals) == set(values)
    for signal in payload_signals(message):
        assert frame.signals[signal.name] == pytest.approx(
            values[signal.name], abs=tolerance(signal)
        ), signal.name
    assert crc8(msg.data, data_id(message)) == msg.data[0]
    assert crc8_oracle(bytes(msg.data[1:]) + bytes([data_id(message)])) == msg.data[0]


@pytest.mark.parametrize("message", CODEC.db.messages, ids=lambda m: m.name)
def test_round_trip_every_signal(message, crc8_oracle):
    @SETTINGS
    @given(values=signal_values(message), counter=st.integers(0, COUNTER_MODULO - 1))
    def run(values, counter):
        check_round_trip(message, values, counter, crc8_oracle)

    run()


@pytest.mark.parametrize("message", CODEC.db.messages, ids=lambda m: m.name)
@pytest.mark.parametrize("end", [0, 1], ids=["all-min", "all-max"])
def test_round_trip_range_extremes(message, end, crc8_oracle):
    values = {
        s.name: value_of(s, raw_range_within_limits(s)[end]) for s in payload_signals(message)
    }
    check_round_trip(message, values, COUNTER_MODULO - 1, crc8_oracle)


@pytest.mark.parametrize("message", CODEC.db.messages, ids=lambda m: m.name)
def test_raw_range_reaches_the_dbc_limits(message):
    # The raw values drawn above really span [minimum, maximum] to within one step.
    for signal in payload_signals(message):
        lo, hi = raw_range_within_limits(signal)
        assert physical(signal, lo) - signal.minimum < abs(signal.scale), signal.name
        assert signal.maximum - physical(signal, hi) < abs(signal.scale), signal.name


def test_counter_wraps_modulo_16():
    message = MESSAGES["UW3_EStop"]
    msg = CODEC.encode(message.name, mid_values(message), COUNTER_MODULO + 3)
    assert CODEC.decode(msg).counter == 3


def all_payload_signals():
    return [
        pytest.param(m, s, id=f"{m.name}.{s.name}")
        for m in CODEC.db.messages
        for s in payload_signals(m)
    ]


def assert_names(exc, message, signal):
    text = str(exc)
    assert message.name in text
    assert signal.name in text


def assert_names_range(exc, signal):
    text = str(exc)
    assert str(signal.minimum) in text
    assert str(signal.maximum) in text


@pytest.mark.parametrize(("message", "signal"), all_payload_signals())
@pytest.mark.parametrize("side", ["above-max", "below-min"])
def test_out_of_range_raises_naming_message_signal_range(message, signal, side):
    step = OUT_OF_RANGE_STEPS * abs(signal.scale)
    bad = signal.maximum + step if side == "above-max" else signal.minimum - step
    values = mid_values(message) | {signal.name: bad}
    with pytest.raises(EncodeError) as info:
        CODEC.encode(message.name, values, 0)
    assert_names(info.value, message, signal)
    assert_names_range(info.value, signal)


@pytest.mark.parametrize(("message", "signal"), all_payload_signals())
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "0"], ids=repr)
def test_non_numbers_raise_naming_message_and_signal(message, signal, bad):
    values = mid_values(message) | {signal.name: bad}
    with pytest.raises(EncodeError) as info:
        CODEC.encode(message.name, values, 0)
    assert_names(info.value, message, signal)


@pytest.mark.parametrize("bad", [math.nan, math.inf, "0"], ids=repr)
def test_non_numbers_error_names_the_range(bad):
    message = MESSAGES["UW3_JointVelCmd_A"]
    signal = message.get_signal_by_name("J1_VelCmd")
    with pytest.raises(EncodeError) as info:
        CODEC.encode(message.name, mid_values(message) | {signal.name: bad}, 0)
    assert_names_range(info.value, signal)


@pytest.mark.parametrize("message", CODEC.db.messages, ids=lambda m: m.name)
def test_unknown_signal_raises_naming_it(message):
    values = mid_values(message) | {"NoSuchSignal": 0}
    with pytest.raises(EncodeError) as info:
        CODEC.encode(message.name, values, 0)
    assert "NoSuchSignal" in str(info.value)
    assert message.name in str(info.value)


@pytest.mark.parametrize("message", CODEC.db.messages, ids=lambda m: m.name)
def test_e2e_signals_cannot_be_set_by_the_caller(message):
    for name in E2E_SIGNAL_NAMES:
        with pytest.raises(EncodeError, match=name):
            CODEC.encode(message.name, mid_values(message) | {name: 0}, 0)


@pytest.mark.parametrize(("message", "signal"), all_payload_signals())
def test_missing_signal_raises_naming_it(message, signal):
    values = mid_values(message)
    del values[signal.name]
    with pytest.raises(EncodeError) as info:
        CODEC.encode(message.name, values, 0)
    assert_names(info.value, message, signal)


def test_unknown_message_raises_listing_known_ones():
    with pytest.raises(EncodeError) as info:
        CODEC.encode("UW3_NoSuchMessage", {}, 0)
    text = str(info.value)
    assert "UW3_NoSuchMessage" in text
    for name in MESSAGES:
        assert name in text


# -- typed messages -----------------------------------------------------------------------


def encode_decode(typed):
    """frames() -> Codec.encode -> Codec.decode -> {name: decoded signals}."""
    decoded = {}
    for counter, (name, signals) in enumerate(typed.frames().items()):
        frame = CODEC.decode(CODEC.encode(name, signals, counter))
        assert frame.name == name
        decoded[name] = frame.signals
    return decoded


def joint_signal(prefix, suffix, joint):
    group = "A" if joint <= 3 else "B"
    return MESSAGES[f"{prefix}_{group}"].get_signal_by_name(f"J{joint}_{suffix}")


def joint_values(prefix, suffix):
    """Six floats, each within its joint's DBC [minimum, maximum]."""
    signals = [joint_signal(prefix, suffix, j) for j in range(1, 7)]
    return st.tuples(
        *(st.floats(s.minimum, s.maximum, allow_nan=False, allow_infinity=False) for s in signals)
    )


def assert_joints_close(got, expected, prefix, suffix):
    assert len(got) == len(expected) == 6
    for j in range(1, 7):
        tol = tolerance(joint_signal(prefix, suffix, j))
        assert got[j - 1] == pytest.approx(expected[j - 1], abs=tol), f"J{j}"


def enum_values(enum):
    return st.sampled_from(list(enum))


SIX_BOOLS = st.tuples(*([st.booleans()] * 6))


@SETTINGS
@given(
    velocities=joint_values("UW3_JointVelCmd", "VelCmd"),
    jaw=enum_values(ValveCommand),
    tool=enum_values(ValveCommand),
)
def test_motion_command_round_trip(velocities, jaw, tool):
    back = MotionCommand.from_frames(encode_decode(MotionCommand(velocities, jaw, tool)))
    assert_joints_close(back.velocities, velocities, "UW3_JointVelCmd", "VelCmd")
    assert (back.jaw, back.tool) == (jaw, tool)


@SETTINGS
@given(positions=joint_values("UW3_JointPos", "Pos"))
def test_joint_positions_round_trip(positions):
    back = JointPositions.from_frames(encode_decode(JointPositions(positions)))
    assert_joints_close(back.positions, positions, "UW3_JointPos", "Pos")


@SETTINGS
@given(velocities=joint_values("UW3_JointVel", "Vel"))
def test_joint_velocities_round_trip(velocities):
    back = JointVelocities.from_frames(encode_decode(JointVelocities(velocities)))
    assert_joints_close(back.velocities, velocities, "UW3_JointVel", "Vel")


@SETTINGS
@given(
    status=st.builds(
        ControllerStatus,
        state=enum_values(ControllerState),
        mode=enum_values(ControlMode),
        request_result=enum_values(RequestResult),
        last_request=enum_values(Request),
        fault_code=enum_values(FaultCode),
        cmd_echo_a=st.integers(0, COUNTER_MODULO - 1),
        cmd_echo_b=st.integers(0, COUNTER_MODULO - 1),
        request_echo=st.integers(0, COUNTER_MODULO - 1),
        joint_faults=SIX_BOOLS,
        jaw_fault=st.booleans(),
        tool_fault=st.booleans(),
        at_min=SIX_BOOLS,
        at_max=SIX_BOOLS,
    )
)
def test_controller_status_round_trip(status):
    assert ControllerStatus.from_frames(encode_decode(status)) == status


@SETTINGS
@given(source=enum_values(EStopSource))
def test_estop_round_trip(source):
    assert EStop.from_frames(encode_decode(EStop(source))) == EStop(source)


@SETTINGS
@given(request=enum_values(Request), mode=enum_values(ControlMode))
def test_control_request_round_trip(request, mode):
    sent = ControlRequest(request, mode)
    assert ControlRequest.from_frames(encode_decode(sent)) == sent


GRIPPER = MESSAGES["UW3_GripperState"]


@SETTINGS
@given(
    jaw_state=enum_values(ActuatorState),
    jaw_opening=st.floats(0.0, GRIPPER.get_signal_by_name("JawOpening").maximum),
    tool_state=enum_values(ActuatorState),
    tool_opening=st.floats(0.0, GRIPPER.get_signal_by_name("ToolOpening").maximum),
)
def test_gripper_state_round_trip(jaw_state, jaw_opening, tool_state, tool_opening):
    back = GripperState.from_frames(
        encode_decode(GripperState(jaw_state, jaw_opening, tool_state, tool_opening))
    )
    assert (back.jaw_state, back.tool_state) == (jaw_state, tool_state)
    jaw_tol = tolerance(GRIPPER.get_signal_by_name("JawOpening"))
    tool_tol = tolerance(GRIPPER.get_signal_by_name("ToolOpening"))
    assert back.jaw_opening_m == pytest.approx(jaw_opening, abs=jaw_tol)
    assert back.tool_opening == pytest.approx(tool_opening, abs=tool_tol)


HEARTBEAT = MESSAGES["UW3_Heartbeat"]
UPTIME = HEARTBEAT.get_signal_by_name("Uptime")
JITTER = HEARTBEAT.get_signal_by_name("CycleJitterP99")
OVERRUNS = HEARTBEAT.get_signal_by_name("LoopOverruns")
# The uptime counter wraps after 2**20 steps of 0.1 s (about 29 h).
UPTIME_WRAP_S = (1 << UPTIME.length) * UPTIME.scale
# The uptime is truncated or rounded to its 0.1 s step: it may lag by up to one step.
UPTIME_TOLERANCE_S = UPTIME.scale + 1e-6


@SETTINGS
@given(
    state=enum_values(ControllerState),
    version=st.integers(*raw_bounds(HEARTBEAT.get_signal_by_name("ProtocolVersion"))),
    uptime=st.floats(0.0, 3 * UPTIME_WRAP_S),
    jitter=st.floats(0.0, 3 * JITTER.maximum),
    overruns=st.integers(0, 5 * (1 << OVERRUNS.length)),
)
def test_heartbeat_round_trip(state, version, uptime, jitter, overruns):
    back = Heartbeat.from_frames(encode_decode(Heartbeat(state, version, uptime, jitter, overruns)))
    assert back.state == state
    assert back.protocol_version == version
    lag = (uptime - back.uptime_s) % UPTIME_WRAP_S
    assert min(lag, UPTIME_WRAP_S - lag) <= UPTIME_TOLERANCE_S
    # Jitter saturates at the DBC maximum; overruns wrap at the signal width.
    assert back.cycle_jitter_p99_s == pytest.approx(
        min(jitter, JITTER.maximum), abs=tolerance(JITTER)
    )
    assert back.loop_overruns == overruns % (1 << OVERRUNS.length)


RX_ERRORS = MESSAGES["UW3_RxErrors"]
RX_FIELDS = {
    "crc": "ErrCrc",
    "unknown_id": "ErrUnknownId",
    "repeated": "ErrRepeated",
    "sequence": "ErrSequence",
    "length": "ErrLength",
    "range": "ErrRange",
}
RX_WIDTHS = {field: RX_ERRORS.get_signal_by_name(sig).length for field, sig in RX_FIELDS.items()}


@SETTINGS
@given(counts=st.fixed_dictionaries({f: st.integers(0, 8 << w) for f, w in RX_WIDTHS.items()}))
def test_rx_error_counts_round_trip_wrapping(counts):
    back = RxErrorCounts.from_frames(encode_decode(RxErrorCounts(**counts)))
    for field, width in RX_WIDTHS.items():
        assert getattr(back, field) == counts[field] % (1 << width), field


def test_rx_error_counts_wrap_examples():
    # Independent arithmetic: 1024 wraps to 0 in a 10-bit field, 300 to 44 in an 8-bit one.
    back = RxErrorCounts.from_frames(encode_decode(RxErrorCounts(crc=1025, repeated=300)))
    assert (back.crc, back.repeated) == (1, 44)


@SETTINGS
@given(
    uptime=st.floats(0.0, 1e7),
    jitter=st.floats(0.0, 1.0),
    overruns=st.integers(0, 10**6),
)
def test_a_heartbeat_past_its_signals_widths_wraps_counts_and_caps_measures(
    uptime, jitter, overruns
) -> None:
    """Uptime and overrun count wrap at the span their bit widths give (2**length steps of
    their scale); the jitter figure reads as its maximum beyond it: never an EncodeError."""
    signals = {s.name: s for s in MESSAGES["UW3_Heartbeat"].signals}
    beat = Heartbeat(ControllerState.ENABLED, 1, uptime, jitter, overruns)
    frame = CODEC.decode(CODEC.encode("UW3_Heartbeat", beat.frames()["UW3_Heartbeat"], 0))
    scale = signals["Uptime"].scale
    span = (1 << signals["Uptime"].length) * scale
    apart = (frame.signals["Uptime"] - uptime) % span  # on the circle the span makes
    assert min(apart, span - apart) <= scale * 1.01
    assert frame.signals["LoopOverruns"] == overruns % (1 << signals["LoopOverruns"].length)
    assert frame.signals["CycleJitterP99"] == pytest.approx(
        min(jitter, signals["CycleJitterP99"].maximum), abs=signals["CycleJitterP99"].scale
    )
