"""Typed UW3 messages in SI units, and the enumerations of the DBC's value tables.

Each message knows the DBC frame(s) it travels in: `frames()` gives ``{message name:
signals}`` for `Codec.encode`, `from_frames()` builds the message back from decoded
signals. Joint-indexed tuples are ordered joint 1 .. `N_JOINTS`; the joint count and
which frame carries which joint are read from the DBC's J<i>_Pos signals.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import ClassVar

from cantools.database.can import Signal

from .codec import load_database
from .urdf import load_robot

Signals = Mapping[str, float]
FrameSignals = dict[str, dict[str, float]]

_POSITION_FRAME_PREFIX = "UW3_JointPos_"
_POSITION_SIGNAL = re.compile(r"J(?P<number>[0-9]+)_Pos")


def _joint_groups() -> dict[str, tuple[int, ...]]:
    """The joints (0-based) of each frame group, from the J<i>_Pos signals of the
    UW3_JointPos_<group> frames; every joint-indexed frame family shares this layout."""
    groups = {}
    for message in load_database().messages:
        if message.name.startswith(_POSITION_FRAME_PREFIX):
            numbers = (_POSITION_SIGNAL.fullmatch(s.name) for s in message.signals)
            group = message.name.removeprefix(_POSITION_FRAME_PREFIX)
            groups[group] = tuple(sorted(int(m["number"]) - 1 for m in numbers if m))
    joints = sorted(j for js in groups.values() for j in js)
    if joints != list(range(len(joints))):
        numbers = [j + 1 for j in joints]
        raise ValueError(f"the DBC's J<i>_Pos signals must number joints 1 .. n, got {numbers}")
    return dict(sorted(groups.items()))


JOINT_GROUPS = _joint_groups()
"""Frame group -> the joints (0-based) its frames carry: {"A": (0, 1, 2), "B": (3, 4, 5)}
for the UW3, whose frames hold three joints each."""
N_JOINTS = sum(len(joints) for joints in JOINT_GROUPS.values())


def joint_frame_names(prefix: str) -> tuple[str, ...]:
    """The frames of one joint-indexed family, e.g. "UW3_JointPos" -> its _A and _B frames."""
    return tuple(f"{prefix}_{group}" for group in JOINT_GROUPS)


class ControllerState(enum.IntEnum):
    BOOT = 0
    DISABLED = 1
    ENABLED = 2
    WATCHDOG = 3
    ESTOP = 4
    FAULT = 5


class ControlMode(enum.IntEnum):
    VELOCITY = 0
    HOLD = 1


class Request(enum.IntEnum):
    NONE = 0
    ENABLE = 1
    DISABLE = 2
    RESET = 3
    SET_MODE = 4


class RequestResult(enum.IntEnum):
    NONE = 0
    ACCEPTED = 1
    REFUSED = 2


class FaultCode(enum.IntEnum):
    NONE = 0
    ENCODER_FAILURE = 1
    LOOP_OVERRUN = 2
    INTERNAL = 3
    COMMAND_SEQUENCE = 4


class ValveCommand(enum.IntEnum):
    """Jaw and gripping-tool valve command; acts only while it is being sent."""

    STOP = 0
    OPEN = 1
    CLOSE = 2


class ActuatorState(enum.IntEnum):
    STOPPED = 0
    OPENING = 1
    CLOSING = 2
    OPEN = 3
    CLOSED = 4
    BLOCKED = 5


class EStopSource(enum.IntEnum):
    BACKEND = 0
    OPERATOR_CONSOLE = 1
    SHIP_SYSTEM = 2
    TEST_TOOL = 3


@cache
def _signal(message: str, name: str) -> Signal:
    return load_database().get_message_by_name(message).get_signal_by_name(name)


def _wrapped(message: str, name: str, value: float) -> float:
    """A counting signal (an uptime, a count) past its range starts again from its
    minimum, as the DBC's width and scale make it."""
    signal = _signal(message, name)
    steps = round((signal.maximum - signal.minimum) / signal.scale) + 1
    return signal.minimum + (int((value - signal.minimum) / signal.scale) % steps) * signal.scale


def _capped(message: str, name: str, value: float) -> float:
    """A measured signal past its range reads as its maximum."""
    return min(value, _signal(message, name).maximum)


def _check_joint_count(values: tuple[float, ...]) -> None:
    if len(values) != N_JOINTS:
        raise ValueError(f"expected {N_JOINTS} joint values, got {len(values)}")


def _joint_frames(prefix: str, suffix: str, values: tuple[float, ...]) -> FrameSignals:
    _check_joint_count(values)
    return {
        f"{prefix}_{group}": {f"J{i + 1}_{suffix}": float(values[i]) for i in joints}
        for group, joints in JOINT_GROUPS.items()
    }


def _joint_values(prefix: str, suffix: str, frames: Mapping[str, Signals]) -> tuple[float, ...]:
    values = [0.0] * N_JOINTS
    for group, joints in JOINT_GROUPS.items():
        signals = frames[f"{prefix}_{group}"]
        for i in joints:
            values[i] = signals[f"J{i + 1}_{suffix}"]
    return tuple(values)


@dataclass(frozen=True)
class EStop:
    source: EStopSource = EStopSource.BACKEND

    def frames(self) -> FrameSignals:
        return {"UW3_EStop": {"Source": int(self.source)}}

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> EStop:
        return cls(EStopSource(int(frames["UW3_EStop"]["Source"])))


@dataclass(frozen=True)
class ControlRequest:
    request: Request
    mode: ControlMode = ControlMode.VELOCITY

    def frames(self) -> FrameSignals:
        return {"UW3_ControlRequest": {"Request": int(self.request), "Mode": int(self.mode)}}

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> ControlRequest:
        s = frames["UW3_ControlRequest"]
        return cls(Request(int(s["Request"])), ControlMode(int(s["Mode"])))


@dataclass(frozen=True)
class MotionCommand:
    """Joint velocity demands (rad/s) and the jaw and tool valve commands."""

    velocities: tuple[float, ...]
    jaw: ValveCommand = ValveCommand.STOP
    tool: ValveCommand = ValveCommand.STOP

    def frames(self) -> FrameSignals:
        frames = _joint_frames("UW3_JointVelCmd", "VelCmd", self.velocities)
        frames["UW3_JointVelCmd_B"] |= {"JawCmd": int(self.jaw), "ToolCmd": int(self.tool)}
        return frames

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> MotionCommand:
        b = frames["UW3_JointVelCmd_B"]
        return cls(
            _joint_values("UW3_JointVelCmd", "VelCmd", frames),
            ValveCommand(int(b["JawCmd"])),
            ValveCommand(int(b["ToolCmd"])),
        )


ROLL_LSB = 2 * math.pi / 65536
"""J6_Pos's scale in the DBC: the continuous roll is a signed 16-bit turn."""

_CONTINUOUS = tuple(joint.continuous for joint in load_robot().arm_joints)
"""Per joint: continuous in the URDF, so it travels wrapped (the wrist roll)."""


def wrap_roll(angle: float) -> float:
    """The roll angle on the wire's grid, wrapped to [-pi, pi) (raw -32768 .. 32767)."""
    raw = round(angle / ROLL_LSB)
    return (((raw + 32768) % 65536) - 32768) * ROLL_LSB


@dataclass(frozen=True)
class JointPositions:
    """Joint angles, rad; the continuous wrist roll travels wrapped to [-pi, pi)."""

    positions: tuple[float, ...]

    def frames(self) -> FrameSignals:
        _check_joint_count(self.positions)
        positions = tuple(
            wrap_roll(q) if continuous else q
            for q, continuous in zip(self.positions, _CONTINUOUS, strict=True)
        )
        return _joint_frames("UW3_JointPos", "Pos", positions)

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> JointPositions:
        return cls(_joint_values("UW3_JointPos", "Pos", frames))


@dataclass(frozen=True)
class JointVelocities:
    velocities: tuple[float, ...]

    def frames(self) -> FrameSignals:
        return _joint_frames("UW3_JointVel", "Vel", self.velocities)

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> JointVelocities:
        return cls(_joint_values("UW3_JointVel", "Vel", frames))


@dataclass(frozen=True)
class ControllerStatus:
    state: ControllerState
    mode: ControlMode = ControlMode.VELOCITY
    request_result: RequestResult = RequestResult.NONE
    last_request: Request = Request.NONE
    fault_code: FaultCode = FaultCode.NONE
    cmd_echo_a: int = 0
    cmd_echo_b: int = 0
    request_echo: int = 0
    joint_faults: tuple[bool, ...] = (False,) * N_JOINTS
    jaw_fault: bool = False
    tool_fault: bool = False
    at_min: tuple[bool, ...] = (False,) * N_JOINTS
    at_max: tuple[bool, ...] = (False,) * N_JOINTS

    def frames(self) -> FrameSignals:
        signals: dict[str, float] = {
            "State": int(self.state),
            "Mode": int(self.mode),
            "RequestResult": int(self.request_result),
            "LastRequest": int(self.last_request),
            "FaultCode": int(self.fault_code),
            "CmdEchoA": self.cmd_echo_a,
            "CmdEchoB": self.cmd_echo_b,
            "RequestEcho": self.request_echo,
            "Jaw_Fault": int(self.jaw_fault),
            "Tool_Fault": int(self.tool_fault),
        }
        for i in range(N_JOINTS):
            signals[f"J{i + 1}_Fault"] = int(self.joint_faults[i])
            signals[f"J{i + 1}_AtMin"] = int(self.at_min[i])
            signals[f"J{i + 1}_AtMax"] = int(self.at_max[i])
        return {"UW3_Status": signals}

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> ControllerStatus:
        s = frames["UW3_Status"]

        def flags(suffix: str) -> tuple[bool, ...]:
            return tuple(bool(s[f"J{i + 1}_{suffix}"]) for i in range(N_JOINTS))

        return cls(
            state=ControllerState(int(s["State"])),
            mode=ControlMode(int(s["Mode"])),
            request_result=RequestResult(int(s["RequestResult"])),
            last_request=Request(int(s["LastRequest"])),
            fault_code=FaultCode(int(s["FaultCode"])),
            cmd_echo_a=int(s["CmdEchoA"]),
            cmd_echo_b=int(s["CmdEchoB"]),
            request_echo=int(s["RequestEcho"]),
            joint_faults=flags("Fault"),
            jaw_fault=bool(s["Jaw_Fault"]),
            tool_fault=bool(s["Tool_Fault"]),
            at_min=flags("AtMin"),
            at_max=flags("AtMax"),
        )


@dataclass(frozen=True)
class RxErrorCounts:
    """Receive errors by kind, each wrapping at its signal's width (see the DBC)."""

    crc: int = 0
    unknown_id: int = 0
    repeated: int = 0
    sequence: int = 0
    length: int = 0
    range: int = 0

    WIDTHS: ClassVar[dict[str, int]] = {
        "crc": 10,
        "unknown_id": 10,
        "repeated": 8,
        "sequence": 8,
        "length": 8,
        "range": 8,
    }
    _SIGNALS: ClassVar[dict[str, str]] = {
        "crc": "ErrCrc",
        "unknown_id": "ErrUnknownId",
        "repeated": "ErrRepeated",
        "sequence": "ErrSequence",
        "length": "ErrLength",
        "range": "ErrRange",
    }

    def frames(self) -> FrameSignals:
        return {
            "UW3_RxErrors": {
                signal: getattr(self, field) % (1 << self.WIDTHS[field])
                for field, signal in self._SIGNALS.items()
            }
        }

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> RxErrorCounts:
        s = frames["UW3_RxErrors"]
        return cls(**{field: int(s[signal]) for field, signal in cls._SIGNALS.items()})


@dataclass(frozen=True)
class GripperState:
    jaw_state: ActuatorState
    jaw_opening_m: float
    tool_state: ActuatorState
    tool_opening: float
    """Gripping-tool opening as a fraction: 0 closed .. 1 fully open."""

    def frames(self) -> FrameSignals:
        return {
            "UW3_GripperState": {
                "JawState": int(self.jaw_state),
                "JawOpening": float(self.jaw_opening_m),
                "ToolState": int(self.tool_state),
                "ToolOpening": float(self.tool_opening),
            }
        }

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> GripperState:
        s = frames["UW3_GripperState"]
        return cls(
            ActuatorState(int(s["JawState"])),
            s["JawOpening"],
            ActuatorState(int(s["ToolState"])),
            s["ToolOpening"],
        )


@dataclass(frozen=True)
class Heartbeat:
    state: ControllerState
    protocol_version: int
    uptime_s: float
    cycle_jitter_p99_s: float
    loop_overruns: int

    def frames(self) -> FrameSignals:
        return {
            "UW3_Heartbeat": {
                "State": int(self.state),
                "ProtocolVersion": self.protocol_version,
                "Uptime": _wrapped("UW3_Heartbeat", "Uptime", self.uptime_s),
                "CycleJitterP99": _capped(
                    "UW3_Heartbeat", "CycleJitterP99", self.cycle_jitter_p99_s
                ),
                "LoopOverruns": int(_wrapped("UW3_Heartbeat", "LoopOverruns", self.loop_overruns)),
            }
        }

    @classmethod
    def from_frames(cls, frames: Mapping[str, Signals]) -> Heartbeat:
        s = frames["UW3_Heartbeat"]
        return cls(
            ControllerState(int(s["State"])),
            int(s["ProtocolVersion"]),
            s["Uptime"],
            s["CycleJitterP99"],
            int(s["LoopOverruns"]),
        )
