"""The DBC and the URDF agree; the DBC follows the frame layout rules; the URDF's shape."""

import math
import xml.etree.ElementTree as ET

import pytest

from protocol import DBC_PATH, URDF_PATH
from protocol.codec import Codec, load_database
from protocol.errors import EncodeError
from protocol.messages import JOINT_GROUPS, N_JOINTS, JointPositions, MotionCommand
from protocol.urdf import load_robot

from .protocol_oracles import raw_bounds

DB = load_database(DBC_PATH)
MESSAGES = {m.name: m for m in DB.messages}
ROBOT = load_robot(URDF_PATH)
URDF_ROOT = ET.parse(URDF_PATH).getroot()

# DBC joint i is the i-th arm joint, base to wrist (URDF comment: "Titan-like order").
ARM_JOINTS = (
    "shoulder_azimuth",
    "shoulder_pitch",
    "elbow_pitch",
    "wrist_pitch",
    "wrist_yaw",
    "wrist_roll",
)
CONTINUOUS_JOINT = 6
TCP_RESOLUTION_M = 0.2e-3
# The URDF comment: "about 2.05 m reach".
NOMINAL_REACH_M = 2.05
REACH_TOLERANCE_M = 0.01
# DBC limits are written with 8 decimals (J6_Pos: -3.14159265): half the last digit.
DBC_DIGITS_TOLERANCE = 0.5e-8
JAW_OPENING_M = 0.1
TCP_OFFSET_X_M = 0.15
URDF_TOLERANCE = 1e-12
CAN_STANDARD_ID_MAX = 0x7FF
CAN_CLASSIC_MAX_LENGTH = 8


def joint_signal(prefix, suffix, joint):
    group = "A" if joint <= 3 else "B"
    return MESSAGES[f"{prefix}_{group}"].get_signal_by_name(f"J{joint}_{suffix}")


def urdf_joint(name):
    (element,) = (j for j in URDF_ROOT.findall("joint") if j.get("name") == name)
    return element


def raw_physical_range(signal):
    lo, hi = raw_bounds(signal)
    return lo * signal.scale + signal.offset, hi * signal.scale + signal.offset


def chain_to_tcp():
    """The joints from the base to the TCP link, in order."""
    by_child = {j.child: j for j in ROBOT.joints}
    chain, link = [], "tcp"
    while link in by_child:
        joint = by_child[link]
        chain.append(joint)
        link = joint.parent
    return chain[::-1]


def lever_m(joint_name):
    """Distance along the chain from a joint to the TCP: the sum of the joint offsets
    after it (an upper bound of its distance to the TCP in any pose)."""
    chain = chain_to_tcp()
    names = [j.name for j in chain]
    after = chain[names.index(joint_name) + 1 :]
    return sum(math.dist((0.0, 0.0, 0.0), j.origin.xyz) for j in after)


# -- DBC vs URDF ------------------------------------------------------------------------


def test_arm_joints_are_the_six_joints_base_to_wrist():
    assert tuple(j.name for j in ROBOT.arm_joints) == ARM_JOINTS
    assert [j.name for j in chain_to_tcp()] == [*ARM_JOINTS, "tcp_fixed"]


def test_the_dbcs_joint_count_is_the_urdfs_actuated_arm_joints():
    actuated_arm = [
        j
        for j in URDF_ROOT.findall("joint")
        if j.get("type") in ("revolute", "continuous") and j.find("mimic") is None
    ]
    assert N_JOINTS == len(actuated_arm) == len(ARM_JOINTS)


@pytest.mark.parametrize(
    ("prefix", "suffix"),
    [("UW3_JointVelCmd", "VelCmd"), ("UW3_JointPos", "Pos"), ("UW3_JointVel", "Vel")],
)
def test_every_joint_frame_family_carries_the_joint_groups(prefix, suffix):
    """Each family's frames, as cantools reads them, hold exactly the joints of their
    group, so the groups read from the position frames hold for the others too."""
    carried = {
        m.name: sorted(s.name for s in m.signals if s.name.endswith(f"_{suffix}"))
        for m in DB.messages
        if m.name.startswith(f"{prefix}_")
    }
    expected = {
        f"{prefix}_{group}": sorted(f"J{i + 1}_{suffix}" for i in joints)
        for group, joints in JOINT_GROUPS.items()
    }
    assert carried == expected
    assert sorted(i for joints in JOINT_GROUPS.values() for i in joints) == list(range(N_JOINTS))


def test_each_joint_travels_in_its_own_signal():
    """Distinct values through the typed messages and the codec come back joint by joint."""
    codec = Codec()
    values = tuple(-0.01 * (i + 1) for i in range(N_JOINTS))  # inside every range
    for message, prefix, suffix in (
        (JointPositions(values), "UW3_JointPos", "Pos"),
        (MotionCommand(values), "UW3_JointVelCmd", "VelCmd"),
    ):
        decoded = {}
        for name, signals in message.frames().items():
            decoded |= codec.decode(codec.encode(name, signals, 0)).signals
        for joint in range(1, N_JOINTS + 1):
            scale = joint_signal(prefix, suffix, joint).scale
            assert decoded[f"J{joint}_{suffix}"] == pytest.approx(-0.01 * joint, abs=scale)


def test_the_status_frame_flags_every_joint():
    names = {s.name for s in MESSAGES["UW3_Status"].signals}
    for flag in ("Fault", "AtMin", "AtMax"):
        joints = {n for n in names if n[0] == "J" and n[1].isdigit() and n.endswith(f"_{flag}")}
        assert joints == {f"J{i}_{flag}" for i in range(1, N_JOINTS + 1)}


@pytest.mark.parametrize("joint", range(1, 6))
def test_position_limits_fit_the_dbc(joint):
    urdf = ROBOT.joint(ARM_JOINTS[joint - 1])
    signal = joint_signal("UW3_JointPos", "Pos", joint)
    assert signal.minimum <= urdf.lower < urdf.upper <= signal.maximum
    raw_lo, raw_hi = raw_physical_range(signal)
    assert raw_lo <= urdf.lower
    assert raw_hi >= urdf.upper


def test_continuous_joint_6_covers_minus_pi_to_pi():
    assert ROBOT.joint(ARM_JOINTS[CONTINUOUS_JOINT - 1]).continuous
    signal = joint_signal("UW3_JointPos", "Pos", CONTINUOUS_JOINT)
    # 16 bits over one full turn.
    assert signal.length == 16
    assert signal.scale * (1 << signal.length) == pytest.approx(2 * math.pi, abs=1e-12)
    assert signal.minimum <= -math.pi + DBC_DIGITS_TOLERANCE
    assert signal.maximum >= math.pi - signal.scale - DBC_DIGITS_TOLERANCE
    assert signal.maximum < math.pi
    raw_lo, raw_hi = raw_physical_range(signal)
    assert raw_lo <= -math.pi + DBC_DIGITS_TOLERANCE
    assert raw_hi >= math.pi - signal.scale - DBC_DIGITS_TOLERANCE


def joint6_frame(angle):
    return {"J4_Pos": 0.0, "J5_Pos": 0.0, "J6_Pos": angle}


def test_codec_encodes_minus_pi_for_joint_6():
    signal = joint_signal("UW3_JointPos", "Pos", CONTINUOUS_JOINT)
    codec = Codec()
    frame = codec.decode(codec.encode("UW3_JointPos_B", joint6_frame(-math.pi), 0))
    assert frame.signals["J6_Pos"] == pytest.approx(-math.pi, abs=signal.scale / 2)


# An 18-bit resolver (the emulator's default) reads pi - 2 pi / 2**18 just below +pi.
RESOLVER_LSB_18 = 2 * math.pi / (1 << 18)


@pytest.mark.parametrize(
    "angle",
    [math.pi - RESOLVER_LSB_18, math.nextafter(math.pi, 0.0), -math.pi, 3 * math.pi - 1e-9],
    ids=["pi-resolver_lsb", "pi-ulp", "-pi", "beyond-one-turn"],
)
def test_every_roll_angle_is_encodable_wrapped(angle):
    """The typed message wraps J6 onto the wire's grid: no angle of the continuous roll
    can be out of range (the codec itself stays strict)."""
    codec = Codec()
    positions = JointPositions((0.0, 0.0, 0.0, 0.0, 0.0, angle))
    frames = {
        name: codec.decode(codec.encode(name, signals, 0)).signals
        for name, signals in positions.frames().items()
    }
    back = JointPositions.from_frames(frames).positions[5]
    signal = joint_signal("UW3_JointPos", "Pos", CONTINUOUS_JOINT)
    error = abs((back - angle + math.pi) % (2 * math.pi) - math.pi)
    assert error <= signal.scale
    assert -math.pi - signal.scale / 2 <= back < math.pi


def test_the_codec_stays_strict_about_j6_beyond_its_range():
    with pytest.raises(EncodeError, match="J6_Pos"):
        Codec().encode("UW3_JointPos_B", joint6_frame(math.pi - 1e-6), 0)


def test_reach_from_the_urdf_joint_origins():
    assert lever_m(ARM_JOINTS[0]) == pytest.approx(NOMINAL_REACH_M, abs=REACH_TOLERANCE_M)


@pytest.mark.parametrize("joint", range(1, 7))
def test_one_position_step_moves_the_tcp_less_than_0_2_mm(joint):
    signal = joint_signal("UW3_JointPos", "Pos", joint)
    lever = lever_m(ARM_JOINTS[joint - 1])
    assert lever > 0
    assert signal.scale * lever < TCP_RESOLUTION_M


def test_worst_case_quantisation_of_all_joints_is_below_0_2_mm_at_the_tcp():
    # Each reading is off by at most half a step; the TCP errors add up at worst.
    total = sum(
        joint_signal("UW3_JointPos", "Pos", j).scale / 2 * lever_m(ARM_JOINTS[j - 1])
        for j in range(1, 7)
    )
    assert total < TCP_RESOLUTION_M


@pytest.mark.parametrize("joint", range(1, 7))
@pytest.mark.parametrize(
    ("prefix", "suffix"), [("UW3_JointVelCmd", "VelCmd"), ("UW3_JointVel", "Vel")]
)
def test_velocity_signals_cover_the_urdf_velocity_limit(prefix, suffix, joint):
    limit = ROBOT.joint(ARM_JOINTS[joint - 1]).velocity
    assert math.isfinite(limit)
    assert limit > 0
    signal = joint_signal(prefix, suffix, joint)
    assert signal.minimum <= -limit
    assert signal.maximum >= limit
    assert signal.is_signed
    assert signal.length == 16
    raw_lo, raw_hi = raw_physical_range(signal)
    assert raw_lo <= signal.minimum
    assert raw_hi >= signal.maximum


def test_jaw_opening_signal_matches_the_urdf_jaw():
    jaw = ROBOT.joint("jaw")
    signal = MESSAGES["UW3_GripperState"].get_signal_by_name("JawOpening")
    assert signal.minimum == 2 * jaw.lower == 0
    assert signal.maximum == pytest.approx(2 * jaw.upper, abs=URDF_TOLERANCE)
    assert raw_physical_range(signal)[1] >= signal.maximum


# -- DBC layout rules -------------------------------------------------------------------


def test_estop_has_the_highest_priority_id():
    assert min(DB.messages, key=lambda m: m.frame_id).name == "UW3_EStop"
    ids = [m.frame_id for m in DB.messages]
    assert len(set(ids)) == len(ids)


def test_every_message_has_its_own_e2e_data_id():
    ids = {}
    for m in DB.messages:
        assert "E2EDataID" in m.dbc.attributes, m.name
        ids[m.name] = m.dbc.attributes["E2EDataID"].value
    assert all(0 < i <= 0xFF for i in ids.values())
    assert len(set(ids.values())) == len(ids)


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
def test_e2e_header_layout(message):
    crc = message.get_signal_by_name("CRC")
    counter = message.get_signal_by_name("AliveCounter")
    assert (crc.start, crc.length, crc.byte_order, crc.is_signed) == (0, 8, "little_endian", False)
    assert (counter.start, counter.length, counter.byte_order, counter.is_signed) == (
        8,
        4,
        "little_endian",
        False,
    )


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
def test_frame_id_and_length(message):
    assert not message.is_extended_frame
    assert 0 <= message.frame_id <= CAN_STANDARD_ID_MAX
    assert 2 <= message.length <= CAN_CLASSIC_MAX_LENGTH


def test_every_cyclic_message_has_a_cycle_time():
    cyclic = [m for m in DB.messages if m.send_type != "Event"]
    assert len(cyclic) == len(DB.messages) - 2
    for m in cyclic:
        assert "GenMsgCycleTime" in m.dbc.attributes, m.name
        assert m.dbc.attributes["GenMsgCycleTime"].value > 0, m.name
    events = {m.name for m in DB.messages if m.send_type == "Event"}
    assert events == {"UW3_EStop", "UW3_ControlRequest"}


# -- the URDF ---------------------------------------------------------------------------


def test_urdf_has_six_revolute_or_continuous_joints_and_a_prismatic_jaw():
    kinds = [j.get("type") for j in URDF_ROOT.findall("joint")]
    assert sum(k in ("revolute", "continuous") for k in kinds) == 6
    assert kinds.count("continuous") == 1
    assert urdf_joint(ARM_JOINTS[-1]).get("type") == "continuous"
    jaw = ROBOT.joint("jaw")
    assert jaw.type == "prismatic"
    assert jaw.actuated
    assert jaw.lower == 0
    assert 2 * jaw.upper == pytest.approx(JAW_OPENING_M, abs=URDF_TOLERANCE)
    assert ROBOT.joint("jaw_mirror").mimic == "jaw"
    assert not ROBOT.joint("jaw_mirror").actuated


def test_tcp_is_0_15_m_beyond_the_wrist_roll_along_x():
    tcp = ROBOT.joint("tcp_fixed")
    assert tcp.type == "fixed"
    assert tcp.child == "tcp"
    assert tcp.parent == ROBOT.joint("wrist_roll").child
    assert tcp.origin.xyz == pytest.approx((TCP_OFFSET_X_M, 0.0, 0.0), abs=URDF_TOLERANCE)
    assert tcp.origin.rpy == pytest.approx((0.0, 0.0, 0.0), abs=URDF_TOLERANCE)


@pytest.mark.parametrize("name", [j.get("name") for j in URDF_ROOT.findall("joint")])
def test_urdf_parser_agrees_with_elementtree(name):
    element = urdf_joint(name)
    joint = ROBOT.joint(name)
    assert joint.type == element.get("type")
    assert joint.parent == element.find("parent").get("link")
    assert joint.child == element.find("child").get("link")
    xyz = [float(v) for v in element.find("origin").get("xyz").split()]
    assert joint.origin.xyz == pytest.approx(xyz, abs=URDF_TOLERANCE)
    limit = element.find("limit")
    if limit is None:
        return
    assert joint.velocity == float(limit.get("velocity"))
    if element.get("type") == "continuous":
        assert (joint.lower, joint.upper) == (-math.inf, math.inf)
    else:
        assert (joint.lower, joint.upper) == (float(limit.get("lower")), float(limit.get("upper")))
        axis = [float(v) for v in element.find("axis").get("xyz").split()]
        assert joint.axis == pytest.approx(axis, abs=URDF_TOLERANCE)


def test_urdf_spot_values():
    # A couple of values read straight from the file, compared with the parser's.
    elbow = urdf_joint("elbow_pitch").find("limit")
    assert float(elbow.get("lower")) == ROBOT.joint("elbow_pitch").lower == -2.356194
    roll = urdf_joint("wrist_roll").find("limit")
    assert float(roll.get("velocity")) == ROBOT.joint("wrist_roll").velocity == 1.047198


def test_link_poses_tcp_matches_the_backend_chain_and_fingers_open_by_the_jaw():
    import numpy as np

    from backend.kinematics import ArmKinematics
    from protocol.urdf import link_poses, load_robot

    robot = load_robot()
    q = np.radians([10, 40, -70, 30, 15, 50])
    poses = link_poses(
        robot, dict(zip([j.name for j in robot.arm_joints], q, strict=True)) | {"jaw": 0.03}
    )
    assert np.allclose(poses["tcp"], ArmKinematics.from_urdf().fk(q), atol=1e-12)
    gap = poses["jaw_left_finger"][:3, 3] - poses["jaw_right_finger"][:3, 3]
    assert np.linalg.norm(gap) == pytest.approx(0.06, abs=1e-12)  # opening = 2 x jaw
