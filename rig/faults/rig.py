"""The fault suite's rig: bus, emulator and (where a case needs one) backend as separate
OS processes on ports of their own, and the emulator's truth as the judge.

Every measurement is taken from the emulator's test harness (`GET /truth`: the plant's
true joint angles and speeds, no resolver noise), never from what the backend believes,
so a backend that thinks the arm stopped cannot pass a case the arm did not. Times are
put on the emulator's clock: its ``time_s`` is CLOCK_MONOTONIC less its start time, and
the backend's event times are CLOCK_MONOTONIC, so one offset, measured on the quickest
harness round trips, maps this process's and the backend's instants onto it.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import httpx

from protocol import timing
from protocol.bearer import bus_authorization
from protocol.timing import wait_until

from ..processes import (
    TOLERANT_SETTINGS,
    ApiToken,
    Rig,
    RigError,
    RigOptions,
    make_tokens,
    start_rig,
    stop_rig,
)

AT_REST_RAD_S = 1e-6
"""A joint slower than this is at rest: the stop ramp ends at an exact zero."""
TRUTH_PERIOD_S = 0.01  # the truth is polled at up to 100 Hz (>= 50 Hz asked for)
STARTUP_ATTEMPTS = 2
REALTIME_PRIORITY = 10
NEAR_FRAME_DEG = (0.0, -25.0, -130.0, -60.0, 0.0, 90.0)
"""Folded back over the ROV, the wrist rolled a quarter turn and pitched down: pitching it
up (joint 4 positive) drives the lower finger onto the frame's front face, 45 mm off."""


@dataclass(frozen=True)
class RigKind:
    backend: bool = True
    """The backend with its API, beside the bus and the emulator."""
    strict: bool = False
    """The configured stale-feedback limit (else the rig's tolerant one)."""
    video: bool = False
    """The emulator's cameras too."""
    posture_deg: tuple[float, ...] | None = None
    """Where the emulator starts the arm (else the configured boot posture)."""


RIG_KINDS = {
    "can": RigKind(backend=False),
    "backend": RigKind(),
    "strict": RigKind(strict=True),
    "video": RigKind(video=True),
    "near-frame": RigKind(posture_deg=NEAR_FRAME_DEG),
    "near-frame-can": RigKind(backend=False, posture_deg=NEAR_FRAME_DEG),
}


class Inconclusive(RuntimeError):
    """The arm was not moving when the fault came (a load-induced stop got there first,
    or the jog could not be held at all): the run proves nothing and is run again."""


def go_realtime() -> None:
    """SCHED_FIFO for the calling thread where allowed (as the rig's own loops do): on a
    loaded machine an ordinary thread is late by up to 100 ms, the watchdog's timeout.
    The processes it starts begin as ordinary ones (as they would run without the suite)."""
    timing.go_realtime(REALTIME_PRIORITY, "the fault suite", reset_on_fork=True)


@dataclass(frozen=True)
class Sample:
    """One truth reading: ``t`` on the emulator's clock (s)."""

    t: float
    q: tuple[float, ...]
    v: tuple[float, ...]
    state: str
    mode: str
    fault_code: str

    @property
    def at_rest(self) -> bool:
        return max(abs(x) for x in self.v) < AT_REST_RAD_S


class Harness:
    """The emulator's test-harness endpoint (test tooling only; the backend never calls it)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.offset_s = 0.0
        """This process's CLOCK_MONOTONIC minus the emulator's ``time_s``."""
        self._best_rtt = float("inf")

    def _call(self, method: str, path: str, body: dict | None = None) -> object:
        data = None if body is None else json.dumps(body).encode()
        headers = {"Content-Type": "application/json", **bus_authorization()}
        request = urllib.request.Request(
            f"{self.url}{path}", data=data, method=method, headers=headers
        )
        try:
            with urllib.request.urlopen(request, timeout=5.0) as response:
                return json.load(response)
        except urllib.error.HTTPError as exc:
            raise RuntimeError(f"harness {method} {path}: {exc.read().decode()}") from None

    def truth(self) -> dict:
        sent = time.monotonic()
        truth = self._call("GET", "/truth")
        got = time.monotonic()
        if got - sent < self._best_rtt:  # the quickest round trip pins the offset best
            self._best_rtt = got - sent
            self.offset_s = (sent + got) / 2 - truth["time_s"]
        return truth

    def sample(self) -> Sample:
        t = self.truth()
        return Sample(
            t["time_s"],
            tuple(t["joints_rad"]),
            tuple(t["joint_speeds_rad_s"]),
            t["controller_state"],
            t["mode"],
            t["fault_code"],
        )

    @property
    def offset_uncertainty_s(self) -> float:
        """How far off `emulator_time` can be: half the quickest harness round trip."""
        return self._best_rtt / 2

    def emulator_time(self, monotonic: float) -> float:
        """An instant of this process (or the backend's events) on the emulator's clock."""
        return monotonic - self.offset_s

    def clearance(self, count: int = 5) -> dict:
        """The arm's ``count`` nearest pairs of solids now, by the world's exact distances."""
        return self._call("GET", f"/clearance?count={count}")

    def events(self, since: int = 0) -> list[dict]:
        """The world's events (jaw, tool, contacts), from index ``since``."""
        return self._call("GET", f"/events?since={since}")

    def inject(self, spec: str, lead_s: float = 0.2) -> float:
        """Schedule ``spec`` (KIND[=VALUE][+DURATION]) ``lead_s`` ahead on the emulator's
        own clock, so its start is known exactly; returns that start (emulator time)."""
        kind, _, duration = spec.partition("+")
        start = self.truth()["time_s"] + lead_s
        timed = f"{kind}@{start:.4f}" + (f"+{duration}" if duration else "")
        self._call("POST", "/faults", {"spec": timed})
        return start

    def clear(self) -> None:
        self._call("DELETE", "/faults")


class TruthRecorder:
    """Polls the truth in a thread while a case runs; the samples are the evidence."""

    def __init__(self, harness: Harness) -> None:
        self.harness = harness
        self.samples: list[Sample] = []
        self.errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> TruthRecorder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        go_realtime()  # an ordinary thread on this machine samples at ~30 Hz
        next_at = time.monotonic()
        while not self._stop.is_set():
            try:
                self.samples.append(self.harness.sample())
            except (OSError, RuntimeError, ValueError):
                self.errors += 1  # the emulator may be gone on purpose (a crash case)
                if self.errors > 20:
                    return
            next_at = max(next_at + TRUTH_PERIOD_S, time.monotonic())
            self._stop.wait(max(0.0, next_at - time.monotonic()))

    def latest(self) -> Sample | None:
        return self.samples[-1] if self.samples else None

    def wait(
        self, predicate: Callable[[Sample], bool], timeout: float, since: float | None = None
    ) -> Sample | None:
        """The first sample from now on (with ``since``: from that emulator time on, taken
        already or not) that satisfies ``predicate``, or None after ``timeout``."""
        start = len(self.samples)
        if since is not None:
            start = next((k for k, s in enumerate(self.samples) if s.t >= since), start)
        found = lambda: next((s for s in self.samples[start:] if predicate(s)), None)  # noqa: E731
        return wait_until(found, timeout, TRUTH_PERIOD_S)

    def first_rest_after(self, t0: float) -> Sample | None:
        """The first at-rest sample after ``t0`` (emulator time) that stays at rest
        through every later sample taken so far."""
        found = None
        for sample in self.samples:
            if sample.t < t0:
                continue
            if sample.at_rest and found is None:
                found = sample
            elif not sample.at_rest:
                found = None
        return found

    def travel_after(self, t_safe: float) -> float:
        """The largest joint travel (rad) after ``t_safe`` relative to the pose then."""
        after = [s for s in self.samples if s.t >= t_safe]
        if not after:
            return float("nan")
        ref = after[0].q
        return max(max(abs(a - b) for a, b in zip(s.q, ref, strict=True)) for s in after)

    def rate_hz(self, t0: float, t1: float) -> float:
        n = sum(t0 <= s.t <= t1 for s in self.samples)
        return n / (t1 - t0) if t1 > t0 else 0.0


class Api:
    """The backend's REST API as one principal sees it."""

    def __init__(self, url: str, token: ApiToken) -> None:
        self.url, self.token = url, token
        headers = {"Authorization": f"Bearer {token.token}"}
        self.http = httpx.Client(base_url=f"{url}/api/v1", headers=headers, timeout=10.0)

    def call(self, method: str, path: str, body: dict | None = None) -> httpx.Response:
        return self.http.request(method, path, json=body)

    def ok(self, method: str, path: str, body: dict | None = None) -> dict:
        """The answer of a call that must succeed; RuntimeError naming the refusal."""
        response = self.call(method, path, body)
        if response.status_code >= 300:
            raise RuntimeError(f"{method} {path}: {response.status_code} {response.text[:200]}")
        return response.json()

    def state(self) -> dict:
        return self.ok("GET", "/state")

    def events(self) -> list[dict]:
        return self.ok("GET", "/events")

    def enable(self, timeout: float = 20.0) -> None:
        """Take control and enable; waits until the controller is ENABLED, no fault."""
        self.ok("POST", "/control/acquire", {})
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.call("POST", "/enable", {}).status_code >= 300:  # 503 while stale
                time.sleep(0.3)
                continue
            for _ in range(20):
                state = self.state()
                controller = state["controller"] or {}
                if controller.get("state") == "ENABLED" and state["fault"] is None:
                    return
                time.sleep(0.1)
        raise RuntimeError(f"the backend did not enable: {self.state()['fault']}")

    def close(self) -> None:
        self.http.close()


@dataclass
class FaultRig:
    """One rig of a kind (see `RIG_KINDS`) and the handles a case needs."""

    kind: str
    rig: Rig
    harness: Harness

    @property
    def backend(self) -> subprocess.Popen | None:
        return self.rig.backend

    @property
    def api_url(self) -> str | None:
        return self.rig.api_url

    @property
    def tokens(self) -> Mapping[str, ApiToken]:
        return self.rig.tokens

    def api(self, name: str = "op") -> Api:
        if self.api_url is None:
            raise RuntimeError(f"a {self.kind!r} rig has no backend")
        return Api(self.api_url, self.tokens[name])

    def ws_url(self) -> str:
        return self.rig.ws_url()

    def loop_pid(self) -> int:
        """The backend's control loop process (`uw3hil backend-loop`, a child of the
        backend's launcher)."""
        for pid in _children(self.backend.pid):
            with contextlib.suppress(OSError):
                if b"backend-loop" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    return pid
        raise RuntimeError("the backend has no control loop process")

    def camera_pid(self) -> int | None:
        """The emulator's camera process (a multiprocessing child), by the parent's pid."""
        emulator = self.rig.emulator
        if emulator is None:
            return None
        for pid in _children(emulator.pid):
            with contextlib.suppress(OSError):
                if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    return pid
        return None


def _children(pid: int) -> list[int]:
    """The processes ``pid`` started that still run (from /proc)."""
    return [
        int(child)
        for task in Path(f"/proc/{pid}/task").iterdir()
        for child in (task / "children").read_text().split()
    ]


def rig_options(kind: str, workdir: Path) -> RigOptions:
    """What a rig of ``kind`` starts (`RIG_KINDS`)."""
    what = RIG_KINDS[kind]
    tokens = make_tokens(
        ("op", "system"), ("viewer", "viewer"), ("flood", "viewer"), ("other", "operator")
    )
    settings = {} if what.strict else dict(TOLERANT_SETTINGS)
    if what.posture_deg is not None:
        settings["UW3HIL_EMULATOR__INITIAL_POSITIONS_DEG"] = json.dumps(list(what.posture_deg))
    return RigOptions(
        video=what.video,
        backend=what.backend,
        tokens=tokens if what.backend else None,
        settings=settings,
        workdir=workdir,
    )


@contextlib.contextmanager
def fault_rig(kind: str) -> Iterator[FaultRig]:
    """A fresh rig of ``kind``; every process it started is stopped on exit (by pid).
    A start-up that times out on a starved machine is tried once more."""
    if kind not in RIG_KINDS:
        raise ValueError(f"rig kind {kind!r}: expected one of {', '.join(RIG_KINDS)}")
    with tempfile.TemporaryDirectory(prefix="uw3hil-faults-") as workdir:
        for attempt in range(STARTUP_ATTEMPTS):
            try:
                rig = start_rig(rig_options(kind, Path(workdir)))
                break
            except RigError:
                if attempt == STARTUP_ATTEMPTS - 1:
                    raise
        try:
            yield FaultRig(kind, rig, Harness(rig.harness_url))
        finally:
            stop_rig(rig)
