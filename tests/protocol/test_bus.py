"""The bus factory: configuration precedence, defaults, errors, and real frame exchange."""

import uuid

import can
import pytest

import protocol.bus
from protocol.bus import BusSpec, open_bus, resolve
from protocol.errors import BusUnavailable

DEFAULT_REMOTE = "ws://127.0.0.1:54701/"
RECV_TIMEOUT_S = 2.0
CAN_ENV = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")
NO_VCAN = "no SocketCAN vcan0 interface on this machine (kernel without AF_CAN or no vcan0)"


@pytest.fixture(autouse=True)
def isolated_can_config(monkeypatch, tmp_path):
    """No python-can configuration from this machine: can.rc, environment, config files."""
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setenv("HOME", str(tmp_path))
    for name in CAN_ENV:
        monkeypatch.delenv(name, raising=False)
    # Only the per-user files remain (now under tmp_path); /etc/can.conf is not ours.
    home_files = [f for f in can.util.CONFIG_FILES if f.startswith("~")]
    monkeypatch.setattr(can.util, "CONFIG_FILES", home_files)


@pytest.fixture
def socketcan(monkeypatch):
    def set_available(available):
        monkeypatch.setattr(protocol.bus, "socketcan_available", lambda *a, **k: available)

    return set_available


def unique_channel():
    return f"uw3-test-{uuid.uuid4().hex}"


def test_default_without_socketcan_is_the_remote_server(socketcan):
    socketcan(False)
    assert resolve() == BusSpec("remote", DEFAULT_REMOTE)


def test_default_with_socketcan_is_vcan0(socketcan):
    socketcan(True)
    assert resolve() == BusSpec("socketcan", "vcan0")


@pytest.mark.parametrize("available", [False, True])
def test_explicit_arguments_win(socketcan, monkeypatch, available):
    socketcan(available)
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can7")
    spec = resolve("virtual", "mine")
    assert (spec.interface, spec.channel) == ("virtual", "mine")


def test_environment_is_honoured_without_arguments(socketcan, monkeypatch):
    socketcan(False)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    spec = resolve()
    assert (spec.interface, spec.channel) == ("virtual", "from-env")


def test_argument_and_environment_combine_per_key(socketcan, monkeypatch):
    socketcan(False)
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    spec = resolve(interface="virtual")
    assert (spec.interface, spec.channel) == ("virtual", "from-env")


def test_environment_interface_alone_gets_its_default_channel(socketcan, monkeypatch):
    socketcan(False)
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    assert resolve() == BusSpec("socketcan", "vcan0")


def test_environment_bitrate_is_passed_as_an_option(socketcan, monkeypatch):
    socketcan(False)
    monkeypatch.setenv("CAN_BITRATE", "1000000")
    spec = resolve("virtual", "x")
    assert dict(spec.options)["bitrate"] == 1_000_000


def test_canrc_in_home_is_honoured(socketcan, tmp_path):
    socketcan(False)
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-canrc\n")
    spec = resolve()
    assert (spec.interface, spec.channel) == ("virtual", "from-canrc")


def test_can_rc_is_honoured(socketcan, monkeypatch):
    socketcan(False)
    monkeypatch.setattr(can, "rc", {"interface": "virtual", "channel": "from-rc"})
    spec = resolve()
    assert (spec.interface, spec.channel) == ("virtual", "from-rc")


def test_unreachable_remote_names_interface_and_channel():
    channel = "ws://127.0.0.1:1/"
    with pytest.raises(BusUnavailable) as info:
        open_bus("remote", channel)
    assert "remote" in str(info.value)
    assert channel in str(info.value)


@pytest.mark.parametrize("call", [resolve, open_bus], ids=["resolve", "open_bus"])
def test_unknown_interface_lists_the_known_ones(call):
    with pytest.raises(BusUnavailable) as info:
        call("no-such-interface", "x")
    text = str(info.value)
    assert "no-such-interface" in text
    for name in can.VALID_INTERFACES:
        assert name in text
    assert "virtual" in text
    assert "socketcan" in text


def exchange(sender, receiver):
    sent = can.Message(arbitration_id=0x123, data=bytes(range(1, 9)), is_extended_id=False)
    sender.send(sent)
    while True:
        got = receiver.recv(RECV_TIMEOUT_S)
        assert got is not None, "no frame received"
        if got.arbitration_id == sent.arbitration_id:
            break
    assert bytes(got.data) == bytes(sent.data)
    assert not got.is_extended_id
    assert got.dlc == len(sent.data)
    return got


def test_two_virtual_buses_exchange_a_frame():
    channel = unique_channel()
    a = open_bus("virtual", channel)
    try:
        b = open_bus("virtual", channel)
        try:
            assert exchange(a, b).arbitration_id == exchange(b, a).arbitration_id
        finally:
            b.shutdown()
    finally:
        a.shutdown()


def test_virtual_buses_on_other_channels_are_separate():
    a = open_bus("virtual", unique_channel())
    try:
        b = open_bus("virtual", unique_channel())
        try:
            a.send(can.Message(arbitration_id=0x42, data=b"\x01", is_extended_id=False))
            assert b.recv(0.1) is None
        finally:
            b.shutdown()
    finally:
        a.shutdown()


@pytest.mark.vcan
@pytest.mark.skipif(not protocol.bus.socketcan_available(), reason=NO_VCAN)
def test_socketcan_vcan0_exchanges_a_frame():
    a = open_bus("socketcan", "vcan0")
    try:
        b = open_bus("socketcan", "vcan0")
        try:
            assert exchange(a, b).arbitration_id == 0x123  # exchange checks the rest
        finally:
            b.shutdown()
    finally:
        a.shutdown()
