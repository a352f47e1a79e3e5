"""The emulated UW3 controller as a CAN node: read -> update -> write, on a schedule.

The physics runs at `internal_rate_hz` (1 ms steps on the grid start + k ms), but the
loop does not wake for every step. It wakes for the next feedback frame (10 ms), the slow
frames, and for what must not wait: an event frame (UW3_EStop, UW3_ControlRequest; the
receive thread wakes the loop), the watchdog's expiry, the end of BOOT, an encoder
fault's start or end, a held-back (delayed) frame's due time and a stopping arm coming
to rest. Each wake-up integrates the physics up to its time: every received frame takes
effect at its receive time (integrate to it, apply it, go on), and every internal event
at its own time, so the trajectory does not depend on when the loop woke.

`read` passes each frame through the E2E receiver (stamped with its receive time): a
rejected frame is counted and never applied. `write` sends feedback on its grid, status
at once on a change, and the slow frames. Nothing raises out of a cycle: an error
latches FAULT (INTERNAL) and stops the arm. ``loop = "per_cycle"`` wakes for every
physics step instead (the same work, a thousand wake-ups a second).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable

import can
import numpy as np

from protocol.can_errors import BusHealth
from protocol.codec import Codec, Frame
from protocol.e2e import E2EReceiver, Verdict, is_classic_data
from protocol.messages import (
    JOINT_GROUPS,
    N_JOINTS,
    ControllerState,
    ControllerStatus,
    ControlMode,
    FaultCode,
    GripperState,
    JointPositions,
    JointVelocities,
    Request,
    RequestResult,
    ValveCommand,
)
from protocol.timing import FixedRateRunner, ScheduledRunner
from protocol.urdf import Robot, load_robot

from .config import EmulatorConfig
from .controller import Controller
from .faults import Faults, FaultSpec
from .gripper import Actuator
from .incoming import FrameDecoder
from .outgoing import FrameEncoder, Reports
from .plant import Plant
from .world.meshes import SceneState
from .world.world import World

log = logging.getLogger(__name__)

WORLD_PERIOD_S = 0.01  # grasps are judged at 100 Hz: the jaw moves 0.5 mm per step
WAKE_FRAMES = ("UW3_EStop", "UW3_ControlRequest")  # event frames: answered at once
COMMAND_FRAME_PREFIX = "UW3_JointVelCmd_"  # then the frame group: the joints it carries
SAME_INSTANT_S = 1e-9  # event times this close to a physics tick are that tick
FAULT_MASKS = ("stuck", "encoder")
FEEDBACK_FRAMES = (JointPositions, JointVelocities, GripperState, ControllerStatus)


class EmulatorNode(Reports):
    def __init__(
        self,
        bus: can.BusABC,
        config: EmulatorConfig | None = None,
        robot: Robot | None = None,
        clock: Callable[[], float] = time.monotonic,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.bus = bus
        self.config = config or EmulatorConfig()
        self.clock = clock
        rng = rng or np.random.default_rng(self.config.resolver.seed)
        self.codec = Codec()
        self.encoder = FrameEncoder(self.codec)
        self.decoder = FrameDecoder(self.codec)
        consumed = self.codec.protected_messages(sender="Backend")
        self.receiver = E2EReceiver(
            consumed,
            self.config.e2e_max_delta,
            self.config.e2e_resync_s,
            self.config.e2e_window,
            self.config.e2e_max_window_errors,
        )
        self._wake_ids = frozenset(i for i, m in consumed.items() if m.name in WAKE_FRAMES)
        self.range_errors = 0
        self.bus_health = BusHealth()
        """The bus's error state from its error frames: logged when it changes, else
        ignored (the controller's own reaction to a failing bus is its watchdog)."""
        self.tx_errors = 0
        self.robot = robot or load_robot()
        self.plant = Plant(self.robot, self.config, rng)
        gripper = self.config.gripper
        self.jaw = Actuator(gripper.jaw_initial_opening_m, 0.1, gripper.jaw_speed_m_s)
        self.tool = Actuator(gripper.tool_initial_opening, 1.0, 1.0 / gripper.tool_stroke_s)
        self.controller = Controller(self.config, self.plant, self.jaw, self.tool)
        self.faults = Faults(rng, [FaultSpec.parse(s) for s in self.config.faults])
        self.faults.on_change = self._faults_changed
        self.physics_dt = 1.0 / self.config.internal_rate_hz
        self.runner: ScheduledRunner | FixedRateRunner = self._make_runner(clock)

        self.inbox: deque[tuple[can.Message, float]] = deque()
        self.lock = threading.Lock()
        """Held by every cycle, and by the harness while it reads or changes the world."""
        self.echo = {**dict.fromkeys(JOINT_GROUPS, 0), "request": 0}
        self._tx_counters: dict[str, int] = {}
        self._frozen = np.zeros(N_JOINTS)
        self._masked = False  # a fault mask (stuck, encoder) is set
        self._restart_clock(clock())
        self._last_status: ControllerStatus | None = None
        self._was_at_rest = True
        self.world = World(self.config.scene, self.robot)
        self._rx_thread: threading.Thread | None = None
        self._loop_thread: threading.Thread | None = None
        self.closed = False

    def _make_runner(self, clock: Callable[[], float]) -> ScheduledRunner | FixedRateRunner:
        config = self.config
        if config.loop == "per_cycle":
            return FixedRateRunner(
                config.internal_rate_hz, clock=clock, realtime_priority=config.realtime_priority
            )
        return ScheduledRunner(
            config.lateness_tolerance_s, clock=clock, realtime_priority=config.realtime_priority
        )

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        """Run the receive thread and the control loop in the background; time (boot,
        fault schedules, the first cycle) counts from here, not from construction."""
        self._restart_clock(self.clock())
        self._rx_thread = threading.Thread(target=self.receive_forever, daemon=True)
        self._loop_thread = threading.Thread(target=self.runner.run, args=(self.cycle,))
        self._rx_thread.start()
        self._loop_thread.start()

    def _restart_clock(self, now: float) -> None:
        self.start_time = self._t = self._planned = now
        self._next_feedback = self._next_slow = self._next_world = now
        self.controller.boot_until = now + self.config.boot_time_s + self.faults.boot_delay()

    def stop(self) -> None:
        self.runner.stop()
        for thread in (self._loop_thread, self._rx_thread):
            if thread is not None:
                thread.join(timeout=2.0)

    def close(self) -> None:
        """Stop, then shut down the bus it was given; again is nothing."""
        self.stop()
        if not self.closed:
            self.closed = True
            self.bus.shutdown()

    def __enter__(self) -> EmulatorNode:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def receive_forever(self) -> None:
        while not self.runner.stopped:
            try:
                msg = self.bus.recv(timeout=0.1)
            except Exception as exc:  # a broken bus must not kill the node silently
                log.error("CAN receive failed: %s", exc)
                time.sleep(0.1)
                continue
            if msg is not None:
                self.receive(msg, self.clock())

    def receive(self, msg: can.Message, received: float) -> None:
        """Queue one frame with its receive time; an event frame wakes the loop."""
        self.inbox.append((msg, received))
        if msg.arbitration_id in self._wake_ids:
            self._wake(received)

    def _wake(self, since: float) -> None:
        if isinstance(self.runner, ScheduledRunner):
            self.runner.wake(since)

    def _faults_changed(self) -> None:
        self._wake(self.clock())  # a fault injected now may start now

    def elapsed(self, now: float) -> float:
        return now - self.start_time

    # -- truth, for the test harness only -------------------------------------------------
    def truth(self) -> dict:
        with self.lock:
            now = self._catch_up(self.clock())
            c = self.controller
            return {
                "time_s": self.elapsed(now),
                "joints_rad": self.plant.q.tolist(),
                "joint_speeds_rad_s": self.plant.v.tolist(),
                "jaw_opening_m": self.jaw.opening,
                "jaw_state": self.jaw.state.name,
                "tool_opening": self.tool.opening,
                "tool_state": self.tool.state.name,
                "controller_state": c.state.name,
                "mode": c.mode.name,
                "fault_code": c.fault_code.name,
                "world": self.world.truth(),
                "loop": self.loop_figures(),
            }

    def clearance(self, count: int) -> dict:
        """The arm's ``count`` nearest pairs of solids now (the harness' `GET /clearance`):
        the state is taken under the loop's lock, the distances measured after it."""
        with self.lock:
            now = self._catch_up(self.clock())
            frozen = self.world.frozen_contact()
        nearest = [] if frozen is None else self.world.nearest(frozen, count)
        return {"time_s": self.elapsed(now), "nearest": [n.to_dict() for n in nearest]}

    def loop_figures(self) -> dict:
        """The loop's own counters: wake-ups and overruns since start, lateness p99 (s)."""
        stats = self.runner.stats
        return {
            "mode": self.config.loop,
            "wakeups": stats.cycles,
            "overruns": stats.overruns,
            "lateness_p99_s": stats.percentile(99),
            "cycle_cpu_s": getattr(self.runner, "cpu_s", None),
        }

    def world_events(self, since: int = 0) -> list:
        with self.lock:
            return self.world.truth()["events"][since:]

    def reset_scene(self) -> None:
        with self.lock:
            self.world.reset()

    def place(self, name: str, pose: np.ndarray | None, frame: str = "base") -> None:
        with self.lock:
            self.world.place(name, pose, frame)

    # -- the cycle --------------------------------------------------------------------------
    def cycle(self, now: float, period: float = 0.0) -> float:
        """Everything up to ``now``; returns when the loop must next wake (monotonic s).
        ``period``: the fixed-rate runner's, whose next wake-up that is."""
        with self.lock:
            try:
                self._catch_up(now)
                self._check_stall(now)
                self.write(now)
            except Exception:
                log.exception("emulator cycle failed; latching FAULT")
                self._jump_to(now)
                self.controller.fault(FaultCode.INTERNAL, now)
                self._skip_grids(now)
            wake = self._next_wake()
            if wake <= now:  # never a busy loop, whatever went wrong
                wake = now + self.physics_dt
            self._planned = now + period if period else wake
            return self._planned

    def _skip_grids(self, now: float) -> None:
        """The feedback and slow frames' next times after ``now``, none sent."""
        due = now + SAME_INSTANT_S
        if due >= self._next_feedback:
            self._next_feedback = _next(self._next_feedback, due, 1 / self.config.feedback_rate_hz)
        if due >= self._next_slow:
            self._next_slow = _next(self._next_slow, due, 1 / self.config.slow_rate_hz)

    def _check_stall(self, now: float) -> None:
        """A wake-up this late against the schedule means the loop stalled."""
        late = now - self._planned
        if late > self.config.overrun_fault_s and self.controller.state != ControllerState.FAULT:
            self.controller.fault(FaultCode.LOOP_OVERRUN, now)

    def _catch_up(self, now: float) -> float:
        """Apply every queued frame at its receive time and integrate up to ``now``
        (never backwards: another thread may have caught up further)."""
        now = max(now, self._t)
        self._events(self._t)
        while self.inbox and self.inbox[0][1] <= now:
            msg, received = self.inbox.popleft()
            self._run_until(received)
            self.handle(msg, received)
            self._events(self._t)
        self._run_until(now)
        return now

    def _bus_said(self, msg: can.Message) -> None:
        was = self.bus_health.state
        try:
            self.bus_health.on_error_frame(msg)
        except ValueError:
            return
        if self.bus_health.state != was:
            log.warning("CAN bus %s (%s)", self.bus_health.state.value, self.bus_health.detail)

    def handle(self, msg: can.Message, now: float) -> Verdict:
        if not is_classic_data(msg):
            # Only classic data frames with an 11-bit ID are the protocol's: an extended
            # frame with a command's number, a remote, FD or error frame is never one.
            if msg.is_error_frame:
                self._bus_said(msg)
            return self.receiver.refuse(Verdict.UNKNOWN_ID)
        verdict = self.receiver.check(msg.arbitration_id, msg.data, now)
        name = self.codec.name_of(msg.arbitration_id)
        # Stopping is always safe: a stop with a good CRC is obeyed even when its
        # counter is out of step (two stop buttons share the ID); it is still counted.
        if name == "UW3_EStop" and verdict in (Verdict.REPEATED, Verdict.SEQUENCE):
            self.controller.estop(now)
        # A command stream that keeps breaking sequence has a second sender (a replay, a
        # duplicating gateway): none of it can be trusted, so the arm stops, latched.
        enabled = self.controller.state == ControllerState.ENABLED
        if enabled and self.receiver.stream_broken(msg.arbitration_id):
            log.warning("%s keeps breaking sequence: two senders? latching FAULT", name)
            self.controller.fault(FaultCode.COMMAND_SEQUENCE, now)
            return verdict
        if not verdict.accepted:
            return verdict
        frame = self.decoder.decode(msg)
        if self.decoder.out_of_range(frame):
            self.range_errors += 1
            self.receiver.take_back(msg.arbitration_id, verdict)  # it changes nothing
            return verdict
        self._apply(frame, now)
        return verdict

    def _apply(self, frame: Frame, now: float) -> None:
        s = frame.signals
        if frame.name == "UW3_EStop":
            self.controller.estop(now)
        elif frame.name == "UW3_ControlRequest":
            self.echo["request"] = frame.counter
            request = Request(int(s["Request"]))
            result = self.controller.request(request, ControlMode(int(s["Mode"])), now)
            if request == Request.ENABLE and result == RequestResult.ACCEPTED:
                self.receiver.restart_streams()  # the new session's streams start afresh
        elif frame.name.startswith(COMMAND_FRAME_PREFIX):
            group = frame.name.removeprefix(COMMAND_FRAME_PREFIX)
            self.echo[group] = frame.counter
            # The valve commands ride in one of the group frames (the DBC says which).
            valves = "JawCmd" in s
            self.controller.command(
                group,
                tuple(s[f"J{i + 1}_VelCmd"] for i in JOINT_GROUPS[group]),
                now,
                jaw=ValveCommand(int(s["JawCmd"])) if valves else None,
                tool=ValveCommand(int(s["ToolCmd"])) if valves else None,
            )

    # -- the physics ------------------------------------------------------------------------
    def _run_until(self, t: float) -> None:
        """Integrate up to ``t``, stopping at every internal event before it, each handled
        at its own time. Between events the plant's lag and the actuators are integrated
        in closed form, which one step does as exactly as any number of 1 ms steps; a
        stop ramp is stepped on the physics grid (start + k / internal_rate_hz)."""
        while self._t < t:
            due = self._next_event()
            end = min(t, due)
            if self.plant.stopping and not self.plant.at_rest:
                tick = self._next_tick()
                if abs(due - tick) < SAME_INSTANT_S:
                    due = tick
                end = min(end, tick)
            self._step(end)
            if end >= due:
                self._events(end)

    def _next_tick(self) -> float:
        """The physics grid's next time after the integrated one: more than
        `SAME_INSTANT_S` after it, since a time on a grid point up to the clock's rounding
        is that point. (The rounding is the monotonic clock's, seconds, and grows with
        uptime: past 2**14 s a margin in units of ticks no longer covered it, the tick
        found could equal the integrated time, and the stop ramp never advanced.)"""
        k = math.floor((self._t - self.start_time) / self.physics_dt)
        tick = self.start_time + (k + 1) * self.physics_dt
        if tick - self._t <= SAME_INSTANT_S:
            tick += self.physics_dt
        return tick

    def _jump_to(self, t: float) -> None:
        """Skip the physics to ``t`` (after a failed cycle: its state is not trusted)."""
        self._t = max(self._t, t)

    def _step(self, end: float) -> None:
        dt = end - self._t
        self._t = end
        if dt > 0:
            self.plant.step(end, dt)
            self.jaw.step(dt)
            self.tool.step(dt)

    def _next_event(self, world: bool = True) -> float:
        """The next time after the integrated one at which the controller (or, with
        ``world``, the world) must act: boot's end, the watchdog's expiry, a fault mask's
        change, a stopping arm reaching rest, the world's next step."""
        c = self.controller
        after = self._t
        times = [self._mask_change(after), self._rest_time()]
        if world:
            times.append(self._next_world)
        if c.state == ControllerState.BOOT:
            times.append(c.boot_until)
        expiry = c.watchdog_expiry()
        if expiry is not None:
            times.append(expiry)
        return min((x for x in times if x > after), default=math.inf)

    def _mask_change(self, after: float) -> float:
        return self.start_time + self.faults.boundaries(FAULT_MASKS, self.elapsed(after))

    def _rest_time(self) -> float:
        rest = self.plant.rest_time()
        return rest if rest is not None and not self.plant.at_rest else math.inf

    def _events(self, t: float) -> None:
        """What happens at ``t`` besides integration: fault masks, the state machine (its
        watchdog ramps from the expiry itself), the world's 100 Hz step."""
        elapsed = self.elapsed(t)
        if self._masked or any(s.kind in FAULT_MASKS for s in self.faults.specs):
            # start + start_s - start may round below start_s: a fault due now is on.
            masks_at = elapsed + SAME_INSTANT_S
            self.plant.stuck = self.faults.joints("stuck", masks_at)
            failed = self.faults.joints("encoder", masks_at)
            self._frozen = np.where(
                failed & ~self.controller.encoder_failed, self.plant.q, self._frozen
            )
            self.controller.encoder_failed = failed
            self._masked = bool(self.plant.stuck.any() or failed.any())
        self.controller.update(t)
        if t >= self._next_world - SAME_INSTANT_S:
            self._next_world = _next(self._next_world, t, WORLD_PERIOD_S)
            self._step_world(elapsed)

    def _next_wake(self) -> float:
        """The earliest of the next frame due out and the next internal event (the
        world's step only where it falls on a wake-up anyway)."""
        internal = self._next_event(world=False)
        return min(self._next_feedback, self._next_slow, self.faults.next_due(), internal)

    def _step_world(self, elapsed: float) -> None:
        """The world sees the true arm; what lies between the fingers blocks them, and a
        solid the arm touches stops the joints that would press it further."""
        world = self.world
        world.step_arm(
            elapsed,
            self.plant.q.tolist(),
            self.jaw.opening,
            self.jaw.command == ValveCommand.CLOSE,
            self.tool.opening,
            self.tool.command == ValveCommand.CLOSE,
        )
        self.jaw.block_at = world.jaw_block_at()
        self.tool.block_at = world.tool_block_at()
        self.plant.set_contact_stops(*world.contact_stops())

    def scene_state(self) -> SceneState:
        """The true state the cameras draw, sampled under the loop's lock."""
        with self.lock:
            now = self._catch_up(self.clock())
            return SceneState(
                time_s=self.elapsed(now),
                joint_positions=tuple(self.plant.q.tolist()),
                jaw_m=self.jaw.opening / 2,
                tool_opening=self.tool.opening,
                tool_pose=tuple(map(tuple, self.world.tool_pose.tolist())),
                board_pose=None if (b := self.world.board_pose) is None else b.tolist(),
                board_frame=self.world.board_frame,
            )

    def write(self, now: float) -> None:
        """Frames due by ``now``; grids whose times differ by a rounding are one instant
        (the slow frames' every tenth feedback time), sent on one wake-up."""
        elapsed = self.elapsed(now)
        due = now + SAME_INSTANT_S
        if self.controller.state == ControllerState.BOOT and self.faults.boot_delay():
            self._skip_grids(now)
            return  # a delayed boot is silent
        status = self.status()
        came_to_rest = self.plant.stopping and self.plant.at_rest and not self._was_at_rest
        self._was_at_rest = self.plant.at_rest
        if due >= self._next_feedback or came_to_rest:  # a stop is confirmed at once
            if due >= self._next_feedback:
                self._next_feedback = _next(
                    self._next_feedback, due, 1 / self.config.feedback_rate_hz
                )
            if self.controller.state != ControllerState.BOOT:
                for message in (self.positions(), self.velocities(), self.gripper_state()):
                    self._send(message, now, elapsed)
            self._send(status, now, elapsed)
        elif status != self._last_status:
            self._send(status, now, elapsed)
        self._last_status = status
        if due >= self._next_slow:
            self._next_slow = _next(self._next_slow, due, 1 / self.config.slow_rate_hz)
            self._send(self.rx_errors(), now, elapsed)
            self._send(self.heartbeat(), now, elapsed)
        for msg in self.faults.due(due):
            self._transmit(msg)


def _next(deadline: float, now: float, period: float) -> float:
    """The next deadline after ``now`` on the grid ``deadline + k * period``."""
    deadline += period
    if deadline <= now:
        deadline += period * math.ceil((now - deadline) / period)
    return deadline
