"""The backend as two processes on the `remote` bus with a real emulator: the loop process
(`uw3hil backend-loop`) and the station (`uw3hil backend-station`), each started here so
the test can kill, stop and restart the loop. The emulator's harness (GET /truth) is the
oracle of what the arm did; the backend's own answers are only what is being checked."""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from backend.loop.messages import AUTHKEY_ENV
from emulator.config import EmulatorConfig
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.messages import ControllerState, Request
from protocol.timing import wait_until
from rig.processes import (
    TOLERANT_SETTINGS,
    Rig,
    free_port,
    remote_rig,
    spawn,
    stop_all,
    wait_for_http,
)
from rig.scenes import DEFAULT_OBJECT, ideal_taps

pytestmark = pytest.mark.processes

TOKEN = "op-token-0123456789abcdef"
STILL_SPEED_RAD_S = 1e-3  # the plant's speed is exactly zero once the controller holds
MOVING_SPEED_RAD_S = 0.02
NOTHING_MOVES_S = 1.5
TIMEOUT_S = 20.0
STARTUP_TIMEOUT_S = 60.0  # generous: a loaded machine imports SciPy and OpenCV slowly


def wait_for(predicate: Callable[[], Any], timeout: float, period: float = 0.02) -> Any:
    return wait_until(predicate, timeout, period)


@dataclass
class Backend:
    """The two processes of the backend, started by hand, on one rig."""

    rig: Rig
    tmp: Path
    socket: str
    env: dict[str, str]
    api_url: str
    loop: subprocess.Popen | None = None
    station: subprocess.Popen | None = None
    started: list[subprocess.Popen] = field(default_factory=list)

    def bus_args(self) -> list[str]:
        return ["-i", self.rig.interface, "-c", self.rig.channel, "--loop-socket", self.socket]

    def start_loop(self) -> None:
        self.loop = spawn("backend-loop", *self.bus_args(), quiet=True, env=self.env)
        self.started.append(self.loop)

    def start_station(self, port: int) -> None:
        args = [*self.bus_args(), "--api-port", str(port)]
        self.station = spawn("backend-station", *args, quiet=True, env=self.env)
        self.started.append(self.station)

    def truth(self) -> dict:
        with urllib.request.urlopen(f"{self.rig.harness_url}/truth", timeout=5) as response:
            return json.load(response)

    def speed(self, truth: dict | None = None) -> float:
        truth = truth or self.truth()
        return float(np.max(np.abs(truth["joint_speeds_rad_s"])))

    def assert_nothing_moves(self, seconds: float = NOTHING_MOVES_S) -> None:
        start = self.truth()
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            truth = self.truth()
            assert self.speed(truth) <= STILL_SPEED_RAD_S, truth["joint_speeds_rad_s"]
            time.sleep(0.02)
        moved = np.max(np.abs(np.subtract(truth["joints_rad"], start["joints_rad"])))
        assert moved < 5e-4, f"the arm moved {moved:.5f} rad"


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    with remote_rig() as running:
        yield running


@pytest.fixture
def backend(rig: Rig, tmp_path: Path) -> Iterator[Backend]:
    port = free_port()
    tokens = f'[{{name = "op", role = "operator", token = "{TOKEN}"}}]'
    # Tolerant of feedback gaps: a loaded CI machine must not latch a stale-feedback
    # fault in the middle of a test whose subject is the processes, not timing.
    env = TOLERANT_SETTINGS | {
        AUTHKEY_ENV: secrets.token_hex(32),
        # This rig's emulator serves no cameras: none to read, so taps are not judged
        # against a view (a camera read but never live refuses them).
        "UW3HIL_BACKEND__STREAMS__ENABLED": "false",
        "UW3HIL_BACKEND__API__TOKENS": tokens,
        "UW3HIL_BACKEND__API__AUDIT_DB": f'"{tmp_path / "audit.sqlite3"}"',
        "UW3HIL_BACKEND__TRIALS__DB": f'"{tmp_path / "trials.sqlite3"}"',
    }
    made = Backend(rig, tmp_path, str(tmp_path / "loop.sock"), env, f"http://127.0.0.1:{port}")
    try:
        made.start_loop()
        made.start_station(port)
        wait_for_http(f"{made.api_url}/api/v1/health", made.started, STARTUP_TIMEOUT_S)
        yield made
    finally:
        for child in made.started:  # a stopped loop cannot end on SIGTERM
            with contextlib.suppress(ProcessLookupError):
                os.kill(child.pid, signal.SIGCONT)
        stop_all(made.started)
        _reset_controller(rig)


def _reset_controller(rig: Rig) -> None:
    """Leave the controller reset and disabled, at rest, for the next test."""
    client = rig.open_client()
    try:
        client.enable(timeout=3.0)
        client.request(Request.DISABLE)
        client.wait_for_state(ControllerState.DISABLED, timeout=3.0)
    finally:
        client.bus.shutdown()


@pytest.fixture
def api(backend: Backend) -> Iterator[httpx.Client]:
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=f"{backend.api_url}/api/v1", headers=headers, timeout=10) as c:
        running = wait_for(lambda: loop_status(c) == "running", STARTUP_TIMEOUT_S)
        assert running, c.get("/state").text
        yield c


def loop_status(api: httpx.Client) -> str:
    return api.get("/state").json()["loop"]["status"]


def ok(response: httpx.Response) -> dict:
    assert response.status_code == 200, (response.status_code, response.text)
    return response.json()


def enable(api: httpx.Client, backend: Backend) -> None:
    ok(api.post("/enable", json={}))
    assert wait_for(lambda: backend.truth()["controller_state"] == "ENABLED", 5.0)


def start_assisted_motion(api: httpx.Client, backend: Backend) -> None:
    ok(api.post("/control/acquire"))
    enable(api, backend)
    ok(api.put("/mode", json={"mode": "assist"}))
    ok(api.post("/targets", json=ideal_taps(load_section("cameras", Cameras), DEFAULT_OBJECT)))
    preview = ok(api.post("/plan", json={}))
    assert preview["duration_s"] >= 3.0, "the arm is already near the goal"
    ok(api.post("/go", json={"plan_id": preview["plan_id"]}))
    moving = wait_for(lambda: backend.speed() > MOVING_SPEED_RAD_S, 10.0)
    assert moving, f"the assisted motion did not start: {api.get('/state').text}"


def ws_first(backend: Backend, wanted: Callable[[dict], bool], send: dict | None = None) -> dict:
    """The first JSON message ``wanted`` accepts on a fresh WebSocket connection (video
    off), after sending ``send`` if given."""
    from websockets.sync.client import connect

    url = backend.api_url.replace("http", "ws", 1) + "/api/v1/ws"
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with connect(url, additional_headers=headers, max_size=None) as ws:
        ws.send('{"type": "video", "enabled": false}')
        if send is not None:
            ws.send(json.dumps(send))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            message = ws.recv(timeout=5.0)
            if isinstance(message, str) and wanted(data := json.loads(message)):
                return data
    raise AssertionError(f"no such message on the WebSocket (sent: {send})")


def ws_state(backend: Backend) -> dict:
    """The first state message of a fresh WebSocket connection."""
    return ws_first(backend, lambda data: data["type"] == "state")


def ws_command(backend: Backend, kind: str) -> dict:
    """The answer to one command sent on a fresh WebSocket connection."""
    return ws_first(backend, lambda data: data.get("id") == "probe", {"type": kind, "id": "probe"})


def time_to_rest(backend: Backend, since: float) -> tuple[float, float]:
    """From the emulator's time ``since`` to its first truth sample at rest, s, and the
    longest gap between the samples taken (the resolution of that figure), s."""
    last, gap = since, 0.0
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        truth = backend.truth()
        gap, last = max(gap, truth["time_s"] - last), truth["time_s"]
        if backend.speed(truth) <= STILL_SPEED_RAD_S:
            return truth["time_s"] - since, gap
    raise AssertionError(f"the arm did not come to rest: {truth['joint_speeds_rad_s']}")


def test_a_killed_loop_stops_the_arm_is_reported_and_nothing_resumes(
    backend: Backend, api: httpx.Client
) -> None:
    emulator = load_section("emulator", EmulatorConfig)
    start_assisted_motion(api, backend)
    before = backend.truth()
    assert backend.speed(before) > MOVING_SPEED_RAD_S
    backend.loop.kill()  # SIGKILL: nothing of the loop runs after this
    backend.loop.wait()
    took, resolution = time_to_rest(backend, before["time_s"])
    bound = emulator.watchdog_timeout_s + emulator.stop_ramp_s
    assert took <= bound + resolution, f"at rest {took:.3f} s after the kill (bound {bound} s)"
    assert backend.truth()["controller_state"] == "WATCHDOG"

    state = wait_for(lambda: (s := api.get("/state").json())["loop"]["status"] == "gone" and s, 2)
    assert state, "GET /state does not say the loop is gone"
    assert state["fault"].startswith("the control loop is gone")
    assert state["activity"] == "hold" and state["motion"] is None
    assert state["link"]["status"] == "down"
    assert "control loop" in state["hint"]
    refused = api.post("/go", json={"plan_id": "0" * 12})
    assert refused.status_code == 409, refused.text
    pushed = ws_state(backend)  # the page's WebSocket says so too
    assert pushed["loop"]["status"] == "gone" and pushed["fault"] == state["fault"]

    backend.start_loop()  # the same socket and key, as an operator would restart it
    assert wait_for(lambda: loop_status(api) == "running", STARTUP_TIMEOUT_S)
    backend.assert_nothing_moves()
    state = api.get("/state").json()
    assert state["activity"] == "hold" and state["pending_plan"] is False
    assert state["fault"] is not None  # the controller is latched: Enable / reset first
    assert api.post("/go", json={"plan_id": "0" * 12}).status_code == 409

    enable(api, backend)  # only now may the arm move again
    ok(api.put("/mode", json={"mode": "teleop"}))
    ok(api.post("/teleop", json={"velocities_rad_s": [0.05, 0, 0, 0, 0, 0]}))
    assert wait_for(lambda: backend.speed() > 0.01, 2.0), "the restarted loop cannot move it"


@pytest.mark.parametrize("command", ["stop", "estop", "ws stop"])
def test_stop_and_estop_reach_the_arm_with_the_loop_stopped(
    backend: Backend, api: httpx.Client, command: str
) -> None:
    start_assisted_motion(api, backend)
    os.kill(backend.loop.pid, signal.SIGSTOP)  # hung: its socket stays open
    try:
        if command == "ws stop":
            answer = ws_command(backend, "stop")
        else:
            answer = ok(api.post(f"/{command}", json={}))
        if command != "estop":  # the stop says what was done instead of a hold
            assert answer["detail"].startswith("e-stop sent"), answer
        # Only the station's own frame can put the controller in ESTOP: the loop is
        # stopped, and its absence alone ends in WATCHDOG.
        assert wait_for(lambda: backend.truth()["controller_state"] == "ESTOP", 2.0)
        assert wait_for(lambda: backend.speed() <= STILL_SPEED_RAD_S, 2.0)
        state = wait_for(
            lambda: (s := api.get("/state").json())["loop"]["status"] == "gone" and s, 2
        )
        assert state and "no state from it" in state["loop"]["detail"]
    finally:
        os.kill(backend.loop.pid, signal.SIGCONT)
    assert wait_for(lambda: loop_status(api) == "running", TIMEOUT_S)
    backend.assert_nothing_moves()


UP = re.compile(r"control loop pid (\d+), station pid (\d+)")


@pytest.mark.parametrize("victim", ["loop", "launcher"])
def test_uw3hil_backend_starts_both_and_fails_when_one_dies(
    rig: Rig, tmp_path: Path, victim: str
) -> None:
    port = free_port()
    env = os.environ | {
        "UW3HIL_BACKEND__API__TOKENS": f'[{{name = "op", role = "operator", token = "{TOKEN}"}}]',
        "UW3HIL_BACKEND__API__AUDIT_DB": f'"{tmp_path / "audit.sqlite3"}"',
        "UW3HIL_BACKEND__TRIALS__DB": f'"{tmp_path / "trials.sqlite3"}"',
    }
    command = [sys.executable, "-m", "rig", "backend", "-i", rig.interface, "-c", rig.channel]
    launcher = subprocess.Popen(
        [*command, "--api-port", str(port)],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env=env,
    )
    try:
        pids = None
        for line in launcher.stderr:
            if match := UP.search(line):
                pids = [int(p) for p in match.groups()]
                break
        assert pids, f"uw3hil backend exited with {launcher.wait()} before starting both"
        drain = threading.Thread(target=launcher.stderr.read, daemon=True)
        drain.start()  # the children log to this pipe too: it must never fill
        wait_for_http(f"http://127.0.0.1:{port}/api/v1/health", [launcher], STARTUP_TIMEOUT_S)
        os.kill(pids[0] if victim == "loop" else launcher.pid, signal.SIGKILL)
        code = launcher.wait(timeout=TIMEOUT_S)
        assert code == (1 if victim == "loop" else -signal.SIGKILL)
        # Neither child outlives the command, however it ended.
        assert wait_for(lambda: not any(_alive(p) for p in pids), 10.0), pids
    finally:
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGTERM)
            launcher.wait(timeout=10)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with contextlib.suppress(FileNotFoundError), open(f"/proc/{pid}/stat") as stat:
        return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    return False
