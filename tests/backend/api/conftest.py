"""The operator API against the real thing: an `EmulatorNode` in real time (its own
threads) on a python-can virtual channel of its own, a real `Backend` with its control
loop, and the FastAPI app of `backend.api.create_app` driven through Starlette's
`TestClient` (as a context manager, so the lifespan runs and the WebSocket hub pushes).

The emulator is the oracle of what the arm really did: ``node.plant.q`` and
``node.plant.v`` are its true joint positions and speeds, sampled under the node's own
lock and never through the backend or the API.

A rig (emulator + backend) lives for a test module; every test gets a fresh `Station`
(new control lock, target and audit log) over it, and the rig is brought back to rest,
mode teleop, not holding the tool, before each test. Tests that need a rig of their own
(a dead bus, an arm left at the goal) make one with `make_rig`; a module may override
`rig` (test_ws.py's reads camera streams).
"""

from __future__ import annotations

import contextlib
import itertools
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.audit import AuditLog
from backend.api.security import TokenStore
from backend.api.station import Station
from backend.app import Backend
from backend.config import ApiConfig, ApiToken, BackendConfig, StreamsConfig
from backend.control.supervisor import Mode
from emulator.config import EmulatorConfig
from emulator.node import EmulatorNode
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.messages import ControllerState
from protocol.timing import wait_until
from rig.scenes import DEFAULT_OBJECT, ideal_taps

API = "/api/v1"

# Tokens (>= 16 characters), one per role plus a second operator.
TOKENS: dict[str, tuple[str, str]] = {
    "op": ("operator", "op-token-0123456789abcdef"),
    "op2": ("operator", "op2-token-0123456789abcdef"),
    "viewer": ("viewer", "viewer-token-0123456789abcdef"),
    "system": ("system", "system-token-0123456789abcdef"),
}
UNKNOWN_TOKEN = "nobody-token-0123456789abcdef"

# "The arm did not move", from the emulator's truth. The plant's speed is exactly zero
# when the controller holds; the position tolerance covers a stop ramp's last creep.
STILL_SPEED_RAD_S = 1e-3
STILL_RAD = 5e-4
# "The arm moved": clearly more than any noise or creep.
MOVING_SPEED_RAD_S = 0.02
MOVED_RAD = 0.01

MIN_MOTION_S = 3.0  # a plan long enough to be interrupted mid-way
MOTION_START_TIMEOUT_S = 10.0
REST_TIMEOUT_S = 5.0
NOTHING_RESUMES_S = 1.0  # watched after a stop: nothing starts again by itself

BOOT_TIMEOUT_S = 5.0
SETTLE_TIMEOUT_S = 5.0
SAMPLE_PERIOD_S = 0.005

# The emulator, the backend's loop, the app and the test share one interpreter (one GIL)
# on a small machine, where a thread holding the GIL may be descheduled for a good part
# of a second. So the rig is configured to tolerate stalls that a real deployment (two
# processes, two machines) never sees: the backend calls feedback stale about 1 s late
# (feedback_jitter_budget_s), and the emulator's watchdog and overrun fault wait
# as long as their bounds allow. It integrates at 500 Hz, its lowest allowed rate, which
# halves what it takes from the interpreter. The API's behaviour depends on none of this.
FEEDBACK_JITTER_BUDGET_S = 1.0
TOLERANT_EMULATOR = EmulatorConfig(
    watchdog_timeout_s=1.0, overrun_fault_s=5.0, internal_rate_hz=500.0
)

_channels = itertools.count()


def wait_for(predicate: Callable[[], Any], timeout: float, period: float = 0.01) -> bool:
    """Poll ``predicate`` until it is truthy or ``timeout`` s have passed; whether it was."""
    return bool(wait_until(predicate, timeout, period))


@dataclass
class Rig:
    """One emulator and one backend on a virtual CAN channel of their own."""

    node: EmulatorNode
    backend: Backend
    buses: tuple[can.BusABC, can.BusABC]
    cameras: Cameras
    emulator_running: bool = True

    # -- truth --------------------------------------------------------------------------
    def q(self) -> np.ndarray:
        with self.node.lock:
            return self.node.plant.q.copy()

    def v(self) -> np.ndarray:
        with self.node.lock:
            return self.node.plant.v.copy()

    def speed(self) -> float:
        return float(np.max(np.abs(self.v())))

    def controller_state(self) -> ControllerState:
        with self.node.lock:
            return self.node.controller.state

    def at_rest(self) -> bool:
        return self.speed() <= STILL_SPEED_RAD_S

    def wait_at_rest(self, timeout: float = SETTLE_TIMEOUT_S) -> bool:
        return wait_for(self.at_rest, timeout)

    @contextlib.contextmanager
    def watch(self) -> Iterator[Watch]:
        """Sample the true joint speeds in the background while the block runs."""
        watch = Watch(self)
        watch.start()
        try:
            yield watch
        finally:
            watch.stop()

    # -- set-up -------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to a known start: no motion, mode teleop, not holding the tool, at rest."""
        backend = self.backend
        backend.stop("test set-up")
        backend.set_mode(Mode.TELEOP)
        backend.set_tool_possession(False)
        if self.emulator_running:
            assert self.wait_at_rest(), f"the arm does not come to rest: {self.v()}"

    def stop_emulator(self) -> None:
        """The controller vanishes from the bus: its feedback stops."""
        self.node.stop()
        self.emulator_running = False

    def close(self) -> None:
        if self.emulator_running:
            self.node.stop()
        self.backend.close()
        for bus in self.buses:
            bus.shutdown()


class Watch:
    """The largest true joint speed and the true positions seen while it runs."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.q_start = rig.q()
        self.q_end = self.q_start
        self.max_speed = 0.0
        self.max_joint_speed = np.zeros(6)
        self.samples = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth-watch", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.q_end = self.rig.q()

    def _run(self) -> None:
        while not self._stop.is_set():
            speed = np.abs(self.rig.v())
            self.max_joint_speed = np.maximum(self.max_joint_speed, speed)
            self.max_speed = max(self.max_speed, float(np.max(speed)))
            self.samples += 1
            self._stop.wait(SAMPLE_PERIOD_S)

    @property
    def max_displacement(self) -> float:
        return float(np.max(np.abs(self.rig.q() - self.q_start)))

    def assert_still(self) -> None:
        assert self.samples > 0
        assert self.max_speed <= STILL_SPEED_RAD_S, (
            f"the arm moved: max true joint speed {self.max_speed:.4f} rad/s"
        )
        assert self.max_displacement <= STILL_RAD, (
            f"the arm moved: {self.max_displacement:.5f} rad from where it was"
        )


def backend_config(streams: StreamsConfig | None = None, **overrides: Any) -> BackendConfig:
    return BackendConfig(
        feedback_jitter_budget_s=FEEDBACK_JITTER_BUDGET_S,
        streams=streams or StreamsConfig(enabled=False),
        **overrides,
    )


def start_rig(config: BackendConfig | None = None) -> Rig:
    """Start the emulator and the backend; return once the controller is out of BOOT and
    the backend sees fresh feedback."""
    channel = f"api-{next(_channels)}"
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    backend_bus = can.Bus(interface="virtual", channel=channel)
    cameras = load_section("cameras", Cameras)
    node = EmulatorNode(emulator_bus, TOLERANT_EMULATOR, rng=np.random.default_rng(7))
    backend = Backend(backend_bus, config or backend_config(), cameras)
    rig = Rig(node, backend, (emulator_bus, backend_bus), cameras)
    node.start()
    backend.start()

    def booted() -> bool:
        state = backend.state
        return (
            state is not None
            and state.valid
            and state.status is not None
            and state.status.state != ControllerState.BOOT
        )

    if not wait_for(booted, BOOT_TIMEOUT_S):
        rig.close()
        raise RuntimeError("the emulated controller did not boot")
    return rig


@dataclass
class Api:
    """A TestClient on a fresh station, with a request helper per principal."""

    client: TestClient
    station: Station
    rig: Rig
    tokens: dict[str, tuple[str, str]] = field(default_factory=lambda: dict(TOKENS))

    def headers(self, who: str | None) -> dict[str, str]:
        if who is None:
            return {}
        token = self.tokens[who][1] if who in self.tokens else who
        return {"Authorization": f"Bearer {token}"}

    def request(self, method: str, path: str, who: str | None = "op", **kw: Any) -> httpx.Response:
        headers = {**self.headers(who), **kw.pop("headers", {})}
        return self.client.request(method, API + path, headers=headers, **kw)

    def get(self, path: str, who: str | None = "op", **kw: Any) -> httpx.Response:
        return self.request("GET", path, who, **kw)

    def post(self, path: str, who: str | None = "op", **kw: Any) -> httpx.Response:
        return self.request("POST", path, who, **kw)

    def put(self, path: str, who: str | None = "op", **kw: Any) -> httpx.Response:
        return self.request("PUT", path, who, **kw)

    def delete(self, path: str, who: str | None = "op", **kw: Any) -> httpx.Response:
        return self.request("DELETE", path, who, **kw)

    def ok(self, method: str, path: str, who: str | None = "op", **kw: Any) -> Any:
        """A request that must succeed; its JSON."""
        response = self.request(method, path, who, **kw)
        assert response.status_code == 200, (method, path, response.status_code, response.text)
        return response.json()

    # -- common steps ---------------------------------------------------------------------
    def state(self) -> dict:
        return self.ok("GET", "/state", "viewer")

    def take_control(self, who: str = "op") -> None:
        assert self.ok("POST", "/control/acquire", who)["holder"] == who

    def enable(self, who: str = "op") -> None:
        self.ok("POST", "/enable", who, json={})
        assert wait_for(lambda: self.rig.controller_state() == ControllerState.ENABLED, 3.0)

    def ready(self, who: str = "op", mode: str = "teleop") -> None:
        """``who`` in control, the controller enabled, the mode set."""
        self.take_control(who)
        self.enable(who)
        self.ok("PUT", "/mode", who, json={"mode": mode})

    def teleop(self, velocities: list[float], who: str = "op") -> httpx.Response:
        return self.post("/teleop", who, json={"velocities_rad_s": velocities})

    def audit(self, limit: int = 1000) -> list[dict]:
        return self.ok("GET", "/audit", "system", params={"limit": limit})

    def wait_state(self, predicate: Callable[[dict], bool], timeout: float) -> dict:
        """The first GET /state that satisfies ``predicate``; fails after ``timeout``."""
        last: dict = {}

        def check() -> bool:
            nonlocal last
            last = self.state()
            return predicate(last)

        assert wait_for(check, timeout, period=0.05), f"state never matched; last: {last}"
        return last


def api_config(tmp_path: Path, **overrides: Any) -> ApiConfig:
    tokens = [ApiToken(name=n, role=role, token=t) for n, (role, t) in TOKENS.items()]
    return ApiConfig(tokens=tokens, audit_db=str(tmp_path / "audit.sqlite3"), **overrides)


@contextlib.contextmanager
def open_api(rig: Rig, config: ApiConfig) -> Iterator[Api]:
    audit = AuditLog(config.audit_db)
    station = Station(rig.backend, config, TokenStore.from_config(config), audit)
    try:
        with TestClient(create_app(station), raise_server_exceptions=False) as client:
            yield Api(client, station, rig)
    finally:
        audit.close()


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    rig = start_rig()
    try:
        yield rig
    finally:
        rig.close()


@pytest.fixture
def make_rig() -> Iterator[Callable[..., Rig]]:
    """Rigs of a test's own (closed afterwards): ``make_rig(config=...)``."""
    rigs: list[Rig] = []

    def make(config: BackendConfig | None = None) -> Rig:
        rigs.append(start_rig(config))
        return rigs[-1]

    yield make
    for made in rigs:
        made.close()


@pytest.fixture
def make_api(tmp_path: Path, rig: Rig) -> Iterator[Callable[..., Api]]:
    """A fresh station and client: ``make_api(rig=..., handover_timeout_s=1.0)``."""
    with contextlib.ExitStack() as stack:
        count = itertools.count()

        def make(on: Rig | None = None, **overrides: Any) -> Api:
            target = on or rig
            if target.emulator_running:
                target.reset()
            directory = tmp_path / f"station-{next(count)}"
            directory.mkdir()
            return stack.enter_context(open_api(target, api_config(directory, **overrides)))

        yield make
        # Leave the shared rig still for the next test, whatever this one did.
        rig.backend.stop("test teardown")


@pytest.fixture
def api(make_api: Callable[..., Api]) -> Api:
    return make_api()


def assert_problem(response: httpx.Response, status: int, error: str) -> dict:
    """A documented error answer: the status, ``{"detail": str, "error": kind}``."""
    assert response.status_code == status, (response.status_code, response.text)
    body = response.json()
    assert body.get("error") == error, body
    assert isinstance(body.get("detail"), str) and body["detail"], body
    return body


def taps_of(rig: Rig, pose: np.ndarray = DEFAULT_OBJECT) -> dict:
    return ideal_taps(rig.cameras, pose)


def truth_tcp(rig: Rig) -> np.ndarray:
    """The TCP of the emulator's true joint positions (the URDF's kinematics)."""
    return rig.backend.kinematics.fk(rig.q())


# Faults that a starved machine causes in the in-process rig, not the API: the
# controller's watchdog, stale feedback, the emulator's own loop overrun.
STARVATION_FAULTS = ("no joint feedback", "WATCHDOG", "LOOP_OVERRUN")


def starved(fault: str | None) -> bool:
    return fault is not None and any(kind in fault for kind in STARVATION_FAULTS)


@dataclass(frozen=True)
class Motion:
    preview: dict
    started: float  # the backend's clock at go, the time base of its events


def start_assisted_motion(
    api: Api, who: str = "op", min_duration_s: float = MIN_MOTION_S
) -> Motion:
    """``who`` in control, assist, a plan to DEFAULT_OBJECT's goal, go; returns once the
    arm really moves (or at once when ``min_duration_s`` is 0)."""
    api.ready(who, "assist")
    api.ok("POST", "/targets", who, json=taps_of(api.rig))
    preview = api.ok("POST", "/plan", who, json={})
    assert preview["duration_s"] >= min_duration_s, "the arm is already near the goal"
    started = api.rig.backend.clock()
    api.ok("POST", "/go", who, json={"plan_id": preview["plan_id"]})
    if min_duration_s > 0:
        moving = wait_for(lambda: api.rig.speed() > MOVING_SPEED_RAD_S, MOTION_START_TIMEOUT_S)
        assert moving, "the arm did not start moving"
    return Motion(preview, started)


def assert_ended_by(api: Api, motion: Motion, reason: str) -> None:
    """The supervisor's events say that the command whose reason starts with ``reason``
    ended the motion, not anything before it. If a starved machine faulted the rig first,
    the test is skipped: it then cannot tell."""
    events = [e for e in api.ok("GET", "/events", "viewer") if e["time_s"] >= motion.started]
    texts = [e["text"] for e in events]
    if any(
        t.startswith(reason) and t.endswith("motion ended, pending commands cleared") for t in texts
    ):
        return
    faults = [t for t in texts if starved(t)]
    if faults:
        pytest.skip(f"the loaded machine starved the in-process rig first: {faults[0]}")
    raise AssertionError(f"the motion was not ended by {reason!r}: {texts}")


def assert_stopped_for_good(api: Api) -> None:
    """The arm comes to rest (truth) and nothing starts again by itself."""
    rig = api.rig
    assert rig.wait_at_rest(REST_TIMEOUT_S), f"the arm does not stop: {rig.v()}"
    with rig.watch() as watch:
        time.sleep(NOTHING_RESUMES_S)
    watch.assert_still()
    state = api.state()
    assert state["activity"] == "hold"
    assert state["motion"] is None
    assert state["pending_plan"] is False
