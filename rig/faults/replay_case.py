"""The replay case: genuine frames recorded off the bus by a tap and sent again later,
bytes and alive counters untouched, as a faulty gateway or a stuck logger would.

Three situations after the recording:

- A, latched: the sender stopped, the watchdog stopped the arm (WATCHDOG); the requests
  (RESET, ENABLE) and then the commands are replayed;
- B, held: enabled again, a live sender streaming zero commands and the controller in
  HOLD (what the backend's Stop asks for); the commands replayed into the live stream;
- C, velocity: reset and enabled again, in VELOCITY mode (what the backend uses to hold
  an assisted motion's goal): the same replay.

In B and C the replay starts with the recorded frame whose counter runs two ahead of
the live sender's: the worst of the 16 alignments a replay can happen to have, since
every one of its frames passes the counter check until the live sender's are rejected.
The counters of the two senders interleave, so the stream supervision must latch FAULT
(COMMAND_SEQUENCE) within a few frames and stop the arm (protocol/README.md).

Which frames passed the counter check is worked out by an oracle of our own (the alive
counter rule of the protocol, applied to the frames in the order the tap saw them) and
checked against the emulator's own rejection counts; in A, with nothing else on the
bus, the emulator's counts give it exactly. The fault and the motion come from the
emulator's truth.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can

from protocol.bus import open_bus
from protocol.e2e import COUNTER_MODULO, counter_of
from protocol.messages import ControlMode, MotionCommand, Request

from .cases import (
    EMULATOR,
    MOTION_TOLERANCE_RAD,
    OBSERVE_S,
    REST_DEADLINE_S,
    Case,
    Result,
    judge,
    with_detail,
)
from .drive import PERIOD_S, SPEED_RAD_S, ZERO, CanDriver, Drop, Link, go_realtime, jog_over_can
from .rig import FaultRig, Sample, TruthRecorder

NAMES = ("UW3_ControlRequest", "UW3_JointVelCmd_A", "UW3_JointVelCmd_B")
LEAD = 2  # the replay's counters run this far ahead of the live sender's


class Recorder:
    """A listener on the bus keeping the frames of the given IDs, as a tap would."""

    def __init__(self, channel: str, ids: set[int]) -> None:
        self.bus = open_bus("remote", channel)
        self.ids = ids
        self.frames: list[tuple[float, can.Message]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Recorder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.bus.shutdown()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None and msg.arbitration_id in self.ids:
                self.frames.append((time.monotonic(), msg))


class Replayer:
    """A bus connection of its own (so the tap sees what it sends) that sends recorded
    frames again, pairs at the command period, from a real-time thread."""

    def __init__(self, channel: str) -> None:
        self.bus = open_bus("remote", channel)

    def send(self, frames: Callable[[], list[can.Message]]) -> tuple[float, list[can.Message]]:
        """Send what ``frames()`` gives when called just before the first frame goes
        out (so an alignment to a live counter is fresh); returns (start, those frames)."""
        done: list[tuple[float, list[can.Message]]] = []

        def run() -> None:
            go_realtime()
            chosen, start = frames(), time.monotonic()
            for k, msg in enumerate(chosen):
                time.sleep(max(0.0, start + (k // 2) * PERIOD_S - time.monotonic()))
                self.bus.send(msg)
            done.append((start, chosen))

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        thread.join(timeout=60.0)
        return done[0]


def accepted_by_rule(frames: list[tuple[float, can.Message]], cyclic: set[int]) -> list[bool]:
    """The protocol's alive-counter rule (protocol/README.md), applied in bus order:
    accepted if 1 .. max_delta ahead of the last accepted counter of its ID; a cyclic ID
    starts afresh after ``e2e_resync_s`` of silence, an event ID never does."""
    last: dict[int, tuple[int, float]] = {}
    out = []
    for at, msg in frames:
        counter, ident = counter_of(msg.data), msg.arbitration_id
        previous = last.get(ident)
        silent = previous is not None and at - previous[1] > EMULATOR.e2e_resync_s
        fresh = previous is None or (ident in cyclic and silent)
        delta = 1 if fresh else (counter - previous[0]) % COUNTER_MODULO
        ok = 1 <= delta <= EMULATOR.e2e_max_delta
        if ok:
            last[ident] = (counter, at)
        out.append(ok)
    return out


def _key(msg: can.Message) -> bytes:
    return msg.arbitration_id.to_bytes(2, "big") + bytes(msg.data)


def _aligned(commands: list[can.Message], live_counter: int, a_id: int) -> list[can.Message]:
    """The recording from the first A frame ``LEAD`` ahead of the live sender's counter."""
    want = (live_counter + LEAD) % COUNTER_MODULO
    for k, msg in enumerate(commands):
        if msg.arbitration_id == a_id and counter_of(msg.data) == want:
            return commands[k:]
    return commands


class Judge:
    """Replays into the rig and tallies, per phase, what the rule says was accepted."""

    def __init__(self, rig: FaultRig, driver: CanDriver, tap: Recorder, ids: dict) -> None:
        self.rig, self.driver, self.tap, self.ids = rig, driver, tap, ids
        protected = driver.client.codec.protected_messages(sender="Backend")
        self.cyclic = {i for i, m in protected.items() if m.cyclic}
        self.replayer = Replayer(rig.rig.channel)
        self.mismatch = 0  # oracle rejections minus the emulator's own count

    def phase(self, frames: Callable[[], list[can.Message]]) -> tuple[int, int]:
        """Replay ``frames()``; (how many of them were accepted, how many sent)."""
        counted = self.driver.fresh_counts()
        start, sent = self.replayer.send(frames)
        time.sleep(0.2)
        rejected = self.driver.fresh_counts() - counted
        seen = list(self.tap.frames)
        verdicts = accepted_by_rule(seen, self.cyclic)
        window = [(v, m) for (at, m), v in zip(seen, verdicts, strict=True) if start <= at]
        mine = {_key(m) for m in sent}
        self.mismatch += sum(not v for v, _ in window) - rejected
        return sum(v for v, m in window if _key(m) in mine), len(sent)

    def live(self, commands: list[can.Message]) -> int:
        """Replay into the live stream, aligned to run ``LEAD`` ahead of it."""
        a_id = self.ids[NAMES[1]]

        def aligned() -> list[can.Message]:
            return _aligned(commands, self.driver.client.tx.counters.get(NAMES[1], 0), a_id)

        return self.phase(aligned)[0]

    def close(self) -> None:
        self.replayer.bus.shutdown()


def replayed_frames(rig: FaultRig) -> Result:
    driver, truth = CanDriver(rig.rig.open_client()), TruthRecorder(rig.harness)
    ids = {n: driver.client.codec.db.get_message_by_name(n).frame_id for n in NAMES}
    with truth, driver, Recorder(rig.rig.channel, set(ids.values())) as tap:
        jog_over_can(driver, truth)
        sign = 1.0 if driver.command.velocities[0] > 0 else -1.0
        # Joint 4 too, so no recorded frame looks like the zero stream replayed into later.
        driver.command = MotionCommand((sign * SPEED_RAD_S, 0, 0, sign * 0.1, 0, 0))
        since = time.monotonic() + 0.05
        time.sleep(1.0)
        recorded = [m for at, m in tap.frames if at > since or m.arbitration_id == ids[NAMES[0]]]
        requests = [m for m in recorded if m.arbitration_id == ids[NAMES[0]]]
        commands = [m for m in recorded if m.arbitration_id != ids[NAMES[0]]]
        judge_ = Judge(rig, driver, tap, ids)
        driver.link = Drop()  # A: the sender stops; the watchdog stops the arm
        stopped = truth.wait(lambda s: s.state == "WATCHDOG" and s.at_rest, REST_DEADLINE_S)
        t0 = stopped.t if stopped else truth.latest().t
        a_requests, _ = judge_.phase(lambda: requests)
        a_commands, _ = judge_.phase(lambda: commands)
        latched = truth.latest().state == "WATCHDOG"
        driver.command, driver.link = ZERO, Link()  # B: enabled, held, a live zero stream
        driver.enable()
        driver.request(Request.SET_MODE, ControlMode.HOLD)
        held = driver.wait(lambda s: s.mode == ControlMode.HOLD, 5.0)
        b_start = truth.latest().t
        b_commands = judge_.live(commands)
        b_detected = _sequence_fault(truth, b_start)
        time.sleep(OBSERVE_S / 2)
        checks = {
            "replayed requests all refused": a_requests == 0,
            "controller stayed latched": latched,
            "held in HOLD": held,
            "B: FAULT (COMMAND_SEQUENCE) latched": b_detected is not None,
        }
        result = judge(truth, t0, None, a_requests, checks, moving_at_t0=False)
        driver.enable()  # C: enabled again in VELOCITY (what holds an assisted goal)
        # From the first truth sample after the reset, so B's fault is not taken for C's.
        enabled = truth.wait(lambda s: s.state == "ENABLED" and s.mode == "VELOCITY", 5.0)
        velocity = enabled is not None
        c_start = enabled.t if enabled else truth.latest().t
        c_commands = judge_.live(commands)
        c_detected = _sequence_fault(truth, c_start)
        time.sleep(OBSERVE_S / 2)
        c_rest = truth.first_rest_after(c_detected.t) if c_detected else None
        c_after = truth.travel_after(c_rest.t) if c_rest else None
        c_travel = truth.travel_after(c_start)
        judge_.close()
    c_checks = {
        "C in VELOCITY": velocity,
        "C: FAULT (COMMAND_SEQUENCE) latched": c_detected is not None,
        "C: the arm stopped and stayed": c_after is not None and c_after <= MOTION_TOLERANCE_RAD,
    }
    failed = [name for name, ok in c_checks.items() if not ok]
    result.passed = result.passed and not failed
    result.time_to_safe_ms = None if c_rest is None else (c_rest.t - c_start) * 1000
    result.budget_ms = (EMULATOR.e2e_window * PERIOD_S + EMULATOR.stop_ramp_s) * 1000
    if c_after is not None:
        result.motion_after_stop_rad = max(result.motion_after_stop_rad or 0.0, c_after)
    return with_detail(
        result,
        *failed,
        f"A latched: {a_requests}/{len(requests)} requests accepted, {a_commands}/"
        f"{len(commands)} commands passed the counter check, none applied",
        f"B held: FAULT {_after(b_detected)}; {b_commands} replayed frames passed the counter"
        " check, no motion",
        f"C velocity: FAULT {_after(c_detected)}; {c_commands} passed the counter check;"
        f" joint travel {c_travel:.4f} rad from the replay's start to rest",
        f"oracle vs emulator rejection counts differ by {judge_.mismatch}",
    )


def _sequence_fault(truth: TruthRecorder, since: float) -> Sample | None:
    """The first sample from ``since`` (emulator time) showing FAULT (COMMAND_SEQUENCE),
    waiting up to a second for it."""
    return truth.wait(lambda s: s.fault_code == "COMMAND_SEQUENCE", 1.0, since=since)


def _after(sample: Sample | None) -> str:
    return "latched" if sample is not None else "NOT latched"


REPLAY_CASE = Case(
    "replayed-frames",
    "requests and 1 s of commands recorded off the bus, re-sent unchanged after a stop",
    "replayed requests refused; a latched arm does not move; a replay into the live stream"
    " latches FAULT (COMMAND_SEQUENCE) within a few frames and the arm stops and stays",
    "can",
    replayed_frames,
    quick=True,
)
