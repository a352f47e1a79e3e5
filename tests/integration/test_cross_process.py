"""The emulator as a separate OS process, driven by a test client over `remote`."""

from __future__ import annotations

import re
import subprocess
import sys
import time

import can
import pytest

from protocol import PACKAGE_DIR
from protocol.client import UW3Client
from protocol.e2e import Verdict
from protocol.messages import (
    ControllerState,
    JointPositions,
    JointVelocities,
    MotionCommand,
    RxErrorCounts,
)
from protocol.timing import wait_until
from rig.processes import remote_rig

pytestmark = pytest.mark.processes

MOVE = MotionCommand((0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
PERIOD = 0.01
MOVED_RAD = 0.02  # 1 s at 0.1 rad/s moves far more than this
STILL_RAD = 2e-4  # resolver noise and quantisation stay well inside this
SILENCE_AT_S = 1.5  # emulator time at which the injected silence starts


def stream(client: UW3Client, command: MotionCommand, seconds: float) -> None:
    deadline = time.monotonic()
    for _ in range(round(seconds / PERIOD)):
        client.command(command)
        deadline += PERIOD
        client.wait_for(lambda c: False, max(0.0, deadline - time.monotonic()))


def positions(client: UW3Client) -> tuple[float, ...]:
    client.wait_for(lambda c: False, 0.05)
    return client.get(JointPositions).positions


def test_enable_move_and_watchdog_across_processes(client):
    assert client.enable()
    start = positions(client)
    stream(client, MOVE, 1.0)
    moved = positions(client)
    assert moved[0] - start[0] > MOVED_RAD
    assert all(abs(a - b) < STILL_RAD for a, b in zip(moved[1:], start[1:], strict=True))
    # Commands stop: the emulator stops the arm by itself and latches WATCHDOG.
    assert client.wait_for_state(ControllerState.WATCHDOG, timeout=3.0)
    assert client.wait_for(lambda c: not any(c.get(JointVelocities).velocities), timeout=3.0)
    rest = positions(client)
    stream(client, MOVE, 0.5)  # latched: new commands do not move it
    assert abs(positions(client)[0] - rest[0]) < STILL_RAD


def test_estop_from_a_second_client_latches(rig, client):
    assert client.enable()
    other = rig.open_client()
    try:
        stream(client, MOVE, 0.3)
        other.estop()
        assert client.wait_for_state(ControllerState.ESTOP, timeout=3.0)
        stream(client, MOVE, 0.3)
        assert client.status.state == ControllerState.ESTOP
        assert not any(client.get(JointVelocities).velocities)
    finally:
        other.close()


def test_malformed_frames_are_counted_and_never_applied(rig, client):
    assert client.enable()
    before = positions(client)
    raw = client.bus
    genuine = client.tx.frames(MOVE)
    bad_crc = bytearray(genuine[0].data)
    bad_crc[0] ^= 0xFF
    junk = [
        can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(bad_crc)),
        can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(genuine[0].data[:7])),
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00" * 8),
    ]
    for _ in range(5):
        for msg in junk:
            raw.send(msg)
        stream(client, MotionCommand((0.0,) * 6), 0.05)
    assert client.wait_for(
        lambda c: (
            (e := c.get(RxErrorCounts)) is not None
            and e.crc >= 5
            and e.length >= 5
            and e.unknown_id >= 5
        ),
        timeout=3.0,
    )
    assert abs(positions(client)[0] - before[0]) < STILL_RAD
    assert client.status.state == ControllerState.ENABLED


def test_silence_fault_stops_all_frames():
    with remote_rig(emulator_args=("--fault", f"silence@{SILENCE_AT_S}")) as rig:
        client = rig.open_client()
        try:
            silenced = wait_until(lambda: rig.truth()["time_s"] > SILENCE_AT_S, 20.0, 0.05)
            assert silenced, f"the emulator's clock never passed {SILENCE_AT_S} s"
            client.poll(0.2)  # frames sent before the silence, still on their way
            assert client.poll(0.5) == 0, "the emulator kept transmitting while silenced"
        finally:
            client.close()


def test_protocol_readme_example_drives_the_emulator(rig, client):
    """The README's from-scratch example, as written, against the real emulator."""
    readme = (PACKAGE_DIR / "README.md").read_text(encoding="utf-8")
    code = re.search(r"## Driving it from scratch.*?```python\n(.*?)```", readme, re.S)[1]
    code = code.replace("ws://127.0.0.1:54701/", rig.channel)
    code = code.replace('"protocol/uw3.dbc"', repr(str(PACKAGE_DIR / "uw3.dbc")))
    assert client.wait_for(lambda c: c.status is not None, 2.0)
    start = positions(client)
    subprocess.run([sys.executable, "-c", code], check=True, timeout=30)
    moved = positions(client)
    assert moved[0] - start[0] > 0.05, "the README example did not move joint 1"
    assert client.wait_for_state(ControllerState.WATCHDOG, timeout=3.0)
    assert client.rx_errors[Verdict.CRC] == 0


def test_record_then_decode_with_uw3hil_and_cantools(rig, client, tmp_path):
    log = tmp_path / "emulator.log"
    recorder = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig",
            "-q",
            "can",
            "record",
            str(log),
            "-i",
            "remote",
            "-c",
            rig.channel,
            "--duration",
            "1.5",
        ]
    )
    assert client.enable()
    stream(client, MOVE, 1.0)
    assert recorder.wait(timeout=20) == 0
    decoded = subprocess.run(
        [sys.executable, "-m", "rig", "can", "decode", str(log)],
        capture_output=True,
        text=True,
        check=True,
    )
    lines = decoded.stdout.splitlines()
    for name in ("UW3_JointPos_A", "UW3_JointVel_B", "UW3_Status", "UW3_JointVelCmd_A"):
        assert any(name in line for line in lines), name
    assert not any("REJECTED" in line for line in lines)
    assert any("State=ENABLED" in line for line in lines)
    with log.open() as stdin:
        cantools_out = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", str(PACKAGE_DIR / "uw3.dbc")],
            stdin=stdin,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    assert "UW3_JointPos_A(" in cantools_out and "J1_Pos:" in cantools_out
