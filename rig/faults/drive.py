"""What drives the arm while a fault is injected: a CAN command stream (as a backend
would send it, through a link that can lose, delay or corrupt frames on the way) and an
operator jogging a joint through the REST API.

Both run in a thread of their own at SCHED_FIFO priority where the OS allows it (as the
backend's and the emulator's loops do): on a shared, loaded machine an ordinary thread
is late by up to 100 ms, which alone would trip the controller's 100 ms watchdog and
blur every figure the suite measures.
"""

from __future__ import annotations

import heapq
import itertools
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from protocol.client import UW3Client
from protocol.messages import (
    N_JOINTS,
    ControllerStatus,
    ControlMode,
    MotionCommand,
    Request,
    RxErrorCounts,
)

from .rig import Api, FaultRig, Inconclusive, Sample, TruthRecorder, go_realtime

PERIOD_S = 0.01  # the backend's default 100 Hz command rate
ZERO = MotionCommand((0.0,) * N_JOINTS)
SPEED_RAD_S = 0.15  # joint 1 (57 % of its limit): a brisk gross motion
STEADY_TIMEOUT_S = 10.0
LATCHED = ("WATCHDOG", "ESTOP", "FAULT")
JOG_ATTEMPTS = 3


@dataclass
class Link:
    """Passes every frame at once. Subclasses lose, hold back or change frames; each
    notes when it first acted (``started``, CLOCK_MONOTONIC) and how often (``count``)."""

    until: float = float("inf")
    """Act on frames sent before this instant (monotonic), pass the rest."""
    started: float | None = None
    count: int = 0

    def __call__(self, msg: can.Message, now: float) -> list[tuple[float, can.Message]]:
        """(delay_s, frame) pairs to put on the bus for ``msg``."""
        if now >= self.until:
            return [(0.0, msg)]
        out = self.act(msg)
        if out != [(0.0, msg)]:
            self.started = now if self.started is None else self.started
            self.count += 1
        return out

    def act(self, msg: can.Message) -> list[tuple[float, can.Message]]:
        return [(0.0, msg)]


@dataclass
class Drop(Link):
    """Every frame lost (its alive counter still advances, as a lost frame's would)."""

    def act(self, msg: can.Message) -> list[tuple[float, can.Message]]:
        return []


@dataclass
class Delay(Link):
    """Every ``every``-th frame (1 = all) delivered ``delay_s`` late."""

    delay_s: float = 0.3
    every: int = 1
    _seen: int = 0

    def act(self, msg: can.Message) -> list[tuple[float, can.Message]]:
        self._seen += 1
        return [(self.delay_s if self._seen % self.every == 0 else 0.0, msg)]


@dataclass
class Corrupt(Link):
    """1 to 3 random bits of the payload flipped; the CRC is left as it was."""

    rng: random.Random = field(default_factory=lambda: random.Random(7))

    def act(self, msg: can.Message) -> list[tuple[float, can.Message]]:
        data = bytearray(msg.data)
        for bit in self.rng.sample(range(len(data) * 8), self.rng.randint(1, 3)):
            data[bit // 8] ^= 1 << (bit % 8)
        bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=data)
        return [(0.0, bad)]


class CanDriver:
    """A command stream at 100 Hz from a real-time thread, with the controller's
    feedback and its receive-error counts taken in between."""

    def __init__(self, client: UW3Client) -> None:
        self.client = client
        self.command = ZERO
        self.link: Link = Link()
        self.sent = 0
        self.rx_totals = dict.fromkeys(RxErrorCounts.WIDTHS, 0)
        """Rejections the controller counted since the driver started (wraps undone)."""
        self.rx_frames = 0  # UW3_RxErrors frames seen: a fresh one proves fresh counts
        self._previous: RxErrorCounts | None = None
        self._held: list[tuple[float, int, can.Message]] = []
        self._order = itertools.count()
        self._actions: list[Callable[[UW3Client], None]] = []
        self._status: ControllerStatus | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        client.listeners.append(self._on_frame)

    def __enter__(self) -> CanDriver:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.client.close()

    # -- from the case's thread --------------------------------------------------------------
    def request(self, request: Request, mode: ControlMode = ControlMode.VELOCITY) -> None:
        self._actions.append(lambda c: c.request(request, mode))

    @property
    def status(self) -> ControllerStatus | None:
        return self._status

    def wait(self, predicate: Callable[[ControllerStatus], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            status = self._status
            if status is not None and predicate(status):
                return True
            time.sleep(0.01)
        return False

    def enable(self, timeout: float = 10.0) -> None:
        """RESET (if needed) then ENABLE, as a backend does; RuntimeError if refused."""
        if not self.wait(lambda s: True, timeout):
            raise RuntimeError("no status from the controller")
        if self._status.state.name != "DISABLED":
            self.request(Request.RESET)
            if not self.wait(lambda s: s.state.name == "DISABLED", timeout):
                raise RuntimeError(f"RESET refused: controller {self._status.state.name}")
        self.request(Request.ENABLE)
        if not self.wait(lambda s: s.state.name == "ENABLED", timeout):
            raise RuntimeError(f"ENABLE refused: controller {self._status.state.name}")

    def rejections(self) -> int:
        return sum(self.rx_totals.values())

    def fresh_counts(self, timeout: float = 3.0) -> int:
        """Total rejections from an UW3_RxErrors frame sent after now (10 Hz)."""
        seen = self.rx_frames
        deadline = time.monotonic() + timeout
        while self.rx_frames < seen + 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.rejections()

    # -- the driver's thread ---------------------------------------------------------------
    def _on_frame(self, frame, now: float) -> None:
        if frame.name == "UW3_Status":
            self._status = self.client.status
        elif frame.name == "UW3_RxErrors":
            errors = self.client.get(RxErrorCounts)
            if self._previous is not None:
                for name, width in RxErrorCounts.WIDTHS.items():
                    step = getattr(errors, name) - getattr(self._previous, name)
                    self.rx_totals[name] += step % (1 << width)
            self._previous = errors
            self.rx_frames += 1

    def _run(self) -> None:
        go_realtime()
        deadline = time.monotonic()
        while not self._stop.is_set():
            while self._actions:
                self._actions.pop(0)(self.client)
            now = time.monotonic()
            link = self.link
            for msg in self.client.tx.frames(self.command):
                for delay, out in link(msg, now):
                    heapq.heappush(self._held, (now + delay, next(self._order), out))
            self._flush()
            deadline = max(deadline + PERIOD_S, time.monotonic() - PERIOD_S)
            while (left := deadline - time.monotonic()) > 0:
                self.client.poll(min(left, 0.002))
                self._flush()

    def _flush(self) -> None:
        now = time.monotonic()
        while self._held and self._held[0][0] <= now:
            self.client.bus.send(heapq.heappop(self._held)[2])
            self.sent += 1


class TeleopDriver:
    """An operator jogging through `POST /teleop` every 50 ms (the deadman is 0.3 s);
    keeps pushing after a fault too, to show that a refused jog moves nothing."""

    def __init__(self, api: Api, velocities: tuple[float, ...], period_s: float = 0.05) -> None:
        self.api, self.velocities, self.period_s = api, velocities, period_s
        self.accepted = self.refused = 0
        self.last_refusal: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> TeleopDriver:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        go_realtime()
        body = {"velocities_rad_s": list(self.velocities), "jaw": "stop", "tool": "stop"}
        next_at = time.monotonic()
        while not self._stop.is_set():
            try:
                response = self.api.call("POST", "/teleop", body)
                if response.status_code < 300:
                    self.accepted += 1
                else:
                    self.refused += 1
                    self.last_refusal = f"{response.status_code} {response.text[:120]}"
            except Exception as exc:  # the backend may be killed on purpose
                self.refused += 1
                self.last_refusal = f"{type(exc).__name__}: {exc}"
            next_at = max(next_at + self.period_s, time.monotonic())
            self._stop.wait(max(0.0, next_at - time.monotonic()))


def direction(sample: Sample | None) -> float:
    """Jog joint 1 toward (and past) zero, so repeated cases stay inside its range."""
    return -1.0 if sample is not None and sample.q[0] > 0 else 1.0


def steady(truth: TruthRecorder, speed: float, timeout: float = STEADY_TIMEOUT_S) -> Sample:
    """The arm moving joint 1 at ~``speed``; RuntimeError if it does not get there or
    the controller latches first (a load-induced watchdog trip, say)."""
    sample = truth.wait(lambda s: abs(s.v[0]) >= 0.8 * abs(speed) or s.state in LATCHED, timeout)
    if sample is None or sample.state in LATCHED:
        raise RuntimeError(f"the arm did not reach a steady jog: {sample or truth.latest()}")
    return sample


def jog_over_can(driver: CanDriver, truth: TruthRecorder) -> int:
    """Enabled and moving joint 1 steadily over CAN; returns how many spurious stops
    (a watchdog tripped by a starved bus server before the fault) were retried."""
    problem = None
    for attempt in range(JOG_ATTEMPTS):
        driver.command = ZERO
        try:
            driver.enable()
            sign = direction(truth.wait(lambda s: True, 5.0))
            driver.command = MotionCommand((sign * SPEED_RAD_S, 0.0, 0.0, 0.0, 0.0, 0.0))
            steady(truth, SPEED_RAD_S)
            return attempt
        except RuntimeError as exc:
            problem = str(exc)
    raise Inconclusive(f"no steady motion in {JOG_ATTEMPTS} attempts: {problem}")


def jog(rig: FaultRig, truth: TruthRecorder, api: Api) -> TeleopDriver:
    """Enabled and jogging joint 1 steadily through the API. A fault latched before the
    fault under test (a starved machine's false alarm) is cleared and the jog retried."""
    problem = None
    for _ in range(JOG_ATTEMPTS):
        try:
            api.enable()
            api.ok("PUT", "/mode", {"mode": "teleop"})  # whatever an earlier case left
        except RuntimeError as exc:
            problem = str(exc)
            continue
        sign = direction(truth.wait(lambda s: True, 5.0))
        teleop = TeleopDriver(rig.api("op"), (sign * SPEED_RAD_S, 0.0, 0.0, 0.0, 0.0, 0.0))
        teleop.__enter__()
        try:
            steady(truth, SPEED_RAD_S)
            problem = api.state()["fault"]
            if problem is None:
                return teleop
        except RuntimeError as exc:
            problem = str(exc)
        teleop.stop()
    raise Inconclusive(f"no steady jog in {JOG_ATTEMPTS} attempts: {problem}")
