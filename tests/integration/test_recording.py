"""Recording a rig run and replaying it: real processes over the `remote` bus.

No timing is asserted here (a busy machine would fail it, not the code): the replay's
timing acceptance is checked on the in-process virtual bus, in tests/rig/test_replay.py.
The listener below measures it anyway and reports the figure.
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from protocol import PACKAGE_DIR
from protocol.bus import open_bus
from protocol.messages import MotionCommand
from protocol.timing import wait_until
from rig.processes import free_port, remote_rig
from rig.recording import EventLog, Recorder, read_events
from rig.replay import Schedule, read_log, schedule

RECORD_S = 2.0
PERIOD_S = 0.01
STILL = MotionCommand((0.0,) * 6)
DECODED = ("UW3_JointPos_A", "UW3_JointVel_B", "UW3_Status", "UW3_JointVelCmd_A")


def uw3hil(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=120
    )


def record_a_run(directory: Path) -> tuple[Path, Path, int]:
    """2 s of a live rig, to .log and .asc at once, while a client enables the arm."""
    log, asc = directory / "run.log", directory / "run.asc"
    with remote_rig() as rig:
        bus = open_bus(rig.interface, rig.channel)
        client = rig.open_client()
        try:
            with Recorder(bus, [log, asc]) as recorder:
                started = time.monotonic()
                assert client.enable()
                while time.monotonic() - started < RECORD_S:
                    client.command(STILL)
                    client.wait_for(lambda c: False, PERIOD_S)
            assert recorder.error is None
        finally:
            client.close()
            bus.shutdown()
    return log, asc, recorder.frames


@pytest.mark.processes
def test_a_recorded_run_decodes_and_replays(tmp_path):
    log, asc, frames = record_a_run(tmp_path)
    assert frames > 100

    decoded = uw3hil("can", "decode", str(log))
    assert decoded.returncode == 0, decoded.stderr
    lines = decoded.stdout.splitlines()
    for name in DECODED:
        assert any(name in line for line in lines), name
    assert not any("REJECTED" in line for line in lines)
    assert any("State=ENABLED" in line for line in lines)
    with log.open() as stdin:
        dbc = str(PACKAGE_DIR / "uw3.dbc")
        cantools = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", dbc],
            stdin=stdin,
            capture_output=True,
            text=True,
            check=True,
            timeout=120,
        ).stdout
    assert "UW3_JointPos_A(" in cantools and "J1_Pos:" in cantools

    # Both files hold the same frames: one Notifier feeds both writers.
    from_log, from_asc = schedule(read_log(log)), schedule(read_log(asc))
    assert [bytes(m.data) for m in from_asc.frames] == [bytes(m.data) for m in from_log.frames]
    assert len(from_log.frames) + sum(from_log.unknown.values()) == frames

    print(replay_onto_a_fresh_bus(log, from_log))


def replay_onto_a_fresh_bus(log: Path, plan: Schedule) -> str:
    """`uw3hil replay` as its own process onto a bus with nothing else on it; a listener
    here checks every frame arrives, in order, and measures the spacing (the figure
    returned; not asserted, see the module's docstring)."""
    arrivals: list[tuple[float, can.Message]] = []
    with remote_rig(with_emulator=False) as fresh:
        listener = open_bus(fresh.interface, fresh.channel)
        ready = threading.Event()

        def listen() -> None:
            ready.set()
            while len(arrivals) < len(plan.frames):
                msg = listener.recv(30.0)  # generous: the replay's own start-up comes first
                if msg is None:
                    return
                arrivals.append((time.monotonic(), msg))

        thread = threading.Thread(target=listen, daemon=True)
        thread.start()
        ready.wait()
        try:
            replay = uw3hil("replay", str(log), "-i", fresh.interface, "-c", fresh.channel)
            thread.join(timeout=30)
        finally:
            listener.shutdown()
    assert replay.returncode == 0, replay.stderr
    assert f"replayed {len(plan.frames)} frames" in replay.stdout
    got = [(m.arbitration_id, bytes(m.data)) for _, m in arrivals]
    assert got == [(m.arbitration_id, bytes(m.data)) for m in plan.frames], "lost or reordered"
    errors = sorted(
        abs((t - arrivals[0][0]) - o) for (t, _), o in zip(arrivals, plan.offsets_s, strict=True)
    )
    figures = (
        f"remote replay, listener in another process: arrival error"
        f" p99 {errors[int(0.99 * len(errors)) - 1] * 1e3:.3f} ms, max {errors[-1] * 1e3:.3f} ms"
        f" over {len(errors)} frames; the command's own: {replay.stdout.splitlines()[1]}"
    )
    return figures


@pytest.mark.processes
def test_sim_record_keeps_the_traffic_and_its_events(tmp_path):
    out = tmp_path / "run"
    channel = f"ws://127.0.0.1:{free_port()}/"
    ports = ["--video-port", str(free_port()), "--harness-port", str(free_port())]
    args = ["sim", "-i", "remote", "-c", channel, *ports, "--no-backend", "--record", str(out)]
    sim = subprocess.Popen(
        [sys.executable, "-m", "rig", "-q", *args],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        for line in sim.stdout:
            if "rig up on" in line:
                break
        else:
            raise AssertionError(f"sim exited with {sim.wait()} before the rig came up")
        recorded = wait_until(lambda: (out / "can.log").stat().st_size > 0, 30.0, 0.05)
        assert recorded, "no frame reached the recording's can.log"
        sim.send_signal(signal.SIGINT)
        assert sim.wait(timeout=30) == 0
    finally:
        if sim.poll() is None:
            sim.kill()
    events = read_events(out / "events.jsonl")
    kinds = [e["kind"] for e in events]
    assert kinds[:4] == ["run_started", "child_started", "child_started", "recording_started"]
    assert [e["name"] for e in events[1:3]] == ["bus", "emulator"]
    assert events[0]["ports"]["harness"] == int(ports[3]) and events[0]["faults"] == []
    stopped = next(e for e in events if e["kind"] == "recording_stopped")
    assert stopped["frames"] > 0 and stopped["error"] is None
    assert kinds[-3:] == ["child_exited", "child_exited", "run_ended"]
    assert all(a["t"] <= b["t"] for a, b in itertools.pairwise(events))
    log_plan = schedule(read_log(out / "can.log"))
    asc_plan = schedule(read_log(out / "can.asc"))
    assert len(log_plan.frames) == len(asc_plan.frames) > 0


def test_the_event_log_is_json_lines_with_wall_clock_stamps(tmp_path):
    path = tmp_path / "events.jsonl"
    before = time.time()
    with EventLog(path) as events:
        events.write("fault_injected", spec="silence@1.5", joint=None)
        events.write("child_started", name="emulator", pid=123, args=("-i", "remote"))
    events.write("after_close", ignored=True)  # a late writer must not raise
    lines = path.read_text().splitlines()
    assert len(lines) == 2
    first, second = (json.loads(line) for line in lines)
    assert first == {
        "t": first["t"],
        "kind": "fault_injected",
        "spec": "silence@1.5",
        "joint": None,
    }
    assert before <= first["t"] <= second["t"] <= time.time() + 1e-3
    assert second["args"] == ["-i", "remote"]


def test_a_recorder_writes_one_bus_to_several_files(tmp_path, virtual_pair):
    tx, rx = virtual_pair
    paths = [tmp_path / "x.log", tmp_path / "x.asc", tmp_path / "x.csv"]
    with Recorder(rx, paths) as recorder:
        for k in range(20):
            tx.send(can.Message(arbitration_id=0x180, is_extended_id=False, data=bytes([k] * 8)))
        assert wait_until(lambda: recorder.frames >= 20, 10.0, 0.01), (
            f"the recorder took in {recorder.frames} of 20 frames"
        )
    for path in paths:
        with can.LogReader(path) as reader:
            assert [m.data[0] for m in reader] == list(range(20)), path.name
