"""The backend as one object: the control loop in its own thread, and the operations an
operator (or a script, or the API of a later layer) asks for. Every operation is checked
against the present state under the loop's lock and either takes effect or raises a
`BackendError` that says why, changing nothing."""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable

import can
import numpy as np

from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.messages import ValveCommand
from protocol.site import SiteConfig
from protocol.timing import FixedRateRunner, wait_until

from .assist import Plan, Target, make_plan, make_target
from .collision.site import SiteClearance
from .config import BackendConfig
from .control.clearance import ClearanceGuard, Zone
from .control.controllers import AssistController, Demand, HoldController, TeleopController
from .control.faults import Fault
from .control.hardware import ArmState, CanHardware
from .control.limits import JointLimits
from .control.manager import ControlManager
from .control.supervisor import Activity, Mode, Supervisor
from .errors import NotReady, PathCollision, WrongMode
from .ik import WdlsSolver
from .kinematics import ArmKinematics
from .vision import Camera, EstimationConfig, PoseEstimate, Taps, checked_pose
from .vision.sources import SourceStream, open_source

ARM_AT_START_M = 0.01  # the arm may have drifted this far from a plan's start


def load_cameras(config: BackendConfig, path: str | None = None) -> Cameras:
    """The calibration the backend believes: its own override, else the rig's cameras.
    An override that leaves a camera's ``source`` out keeps the rig's."""
    rig = load_section("cameras", Cameras, path)
    if config.cameras is None:
        return rig
    sources = {
        name: getattr(rig, name).source
        for name in ("left", "right")
        if getattr(config.cameras, name).source is None
    }
    return config.cameras.model_copy(
        update={
            name: getattr(config.cameras, name).model_copy(update={"source": source})
            for name, source in sources.items()
        }
    )


def estimation_config(config: BackendConfig) -> EstimationConfig:
    """The estimator's limits with the configured noise model (``[backend.estimation]``)."""
    return EstimationConfig(**config.estimation.model_dump())


def open_streams(config: BackendConfig, cameras: Cameras | None = None) -> dict[str, SourceStream]:
    """The camera streams the configuration asks for (none when they are off), each from
    its source (`StreamsConfig.source`)."""
    streams = config.streams
    if not streams.enabled:
        return {}
    return {
        name: open_source(
            streams.source(name, cameras),
            name,
            streams.stall_timeout_s,
            jpeg_quality=streams.jpeg_quality,
        )
        for name in ("left", "right")
    }


def checked_teleop(velocities: tuple[float, ...], kinematics: ArmKinematics) -> np.ndarray:
    """One finite velocity per joint within the URDF's limits (rad/s), else ValueError."""
    v = np.asarray(velocities, dtype=float)
    if v.shape != (kinematics.n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"tele-operation needs {kinematics.n} finite joint velocities in rad/s")
    over = np.abs(v) > kinematics.velocity_limits
    if over.any():
        i = int(np.flatnonzero(over)[0])
        raise ValueError(
            f"joint {i + 1} ({kinematics.names[i]}): {v[i]:.3f} rad/s exceeds its "
            f"limit {kinematics.velocity_limits[i]:.3f} rad/s"
        )
    return v


def make_limits(config: BackendConfig, kin: ArmKinematics) -> JointLimits:
    margin = math.radians(config.soft_limit_margin_deg)
    return JointLimits(
        soft_lower=kin.lower + margin,
        soft_upper=kin.upper - margin,
        velocity=kin.velocity_limits,
        acceleration=np.array(config.accel_limit_rad_s2),
        deadband=config.deadband_compensation * kin.velocity_limits,
        soft_limit_gain=config.soft_limit_gain,
    )


def make_guard(site: SiteClearance) -> ClearanceGuard:
    config = site.config
    return ClearanceGuard(
        pairs=lambda q: site.pairs_near(q, site.grasp),
        obstacles=site.obstacles,
        obstacle_zone=Zone(
            config.slowdown_clearance_mm / 1000,
            config.stop_clearance_mm / 1000,
            config.creep_scale,
        ),
        self_zone=Zone(
            config.self_slowdown_clearance_mm / 1000,
            config.self_stop_clearance_mm / 1000,
            config.creep_scale,
        ),
        lookahead_s=config.lookahead_s,
    )


def plan_from_state(
    target: Target,
    state: ArmState | None,
    mode: Mode,
    kinematics: ArmKinematics,
    solver: WdlsSolver,
    limits: JointLimits,
    config: BackendConfig,
    site: SiteClearance | None = None,
) -> Plan:
    """A checked plan from the arm's state ``state``; refused without fresh feedback or
    outside mode assist, and (with ``site``) when the path comes too close to the site
    or to the arm itself. Pure: the caller stores it where the loop will find it."""
    if state is None or not state.valid:
        raise NotReady("no joint feedback from the controller")
    if mode != Mode.ASSIST:
        raise WrongMode(f"planning needs mode 'assist'; the mode is {mode.value!r}")
    plan = make_plan(
        target,
        state.q,
        kinematics,
        solver,
        limits.soft_lower,
        limits.soft_upper,
        config.planner,
        limit_margin_rad=math.radians(config.soft_limit_margin_deg),
    )
    if site is not None:
        check_clearance(plan, site)
    return plan


def grasp_point(target: Target, site: SiteClearance) -> np.ndarray:
    """What the target is for (base frame, m): the estimated object's origin; for a goal
    given without an estimate, the point the goal stands off from by the target's offset
    along its approach, from the jaw or, with the tool held, from the tool's jaws."""
    if target.estimate is not None:
        return np.asarray(target.estimate.position, dtype=float)
    reach = target.offset_m + (site.tool_length_m if target.holding_tool else 0.0)
    return target.goal[:3, 3] + reach * target.goal[:3, 0]


def check_clearance(plan: Plan, site: SiteClearance) -> None:
    """Refuse a plan whose path comes nearer the site or the arm than the margins."""
    check = plan.check
    grasp = grasp_point(plan.target, site)
    verdict = site.check_path(check.q_path, check.times, grasp)
    if verdict.ok:
        return
    at_s = float(verdict.time_s)
    start_s, end_s, nearest = site.too_close(check.q_path, check.times, at_s, grasp)
    body, other, clearance_mm = verdict.body, verdict.other, float(verdict.clearance_mm)
    if nearest is not None:  # the stretch's worst, not only where the check first stopped
        body, other, clearance_mm = nearest.body, nearest.other, nearest.distance_m * 1000
    collision = {
        "bodies": [body, other],
        "clearance_mm": round(clearance_mm, 1),
        "margin_mm": site.margin_mm(other),
        "at_s": round(at_s, 2),
        "fraction": round(float(verdict.fraction), 3),
        "stretch_s": [round(start_s, 2), round(end_s, 2)],
    }
    duration = plan.duration_s
    raise PathCollision(
        f"path refused: {body} would come within {max(clearance_mm, 0.0):.0f} mm of {other} "
        f"(the margin is {site.margin_mm(other):.0f} mm) from {100 * start_s / duration:.0f} % "
        f"to {100 * end_s / duration:.0f} % of the path (t = {start_s:.1f} .. {end_s:.1f} s "
        f"of {duration:.1f} s)",
        collision,
        plan,
    )


class Backend:
    def __init__(
        self,
        bus: can.BusABC,
        config: BackendConfig | None = None,
        cameras: Cameras | None = None,
        clock: Callable[[], float] = time.monotonic,
        site: SiteConfig | None = None,
    ) -> None:
        self.config = config = config or BackendConfig()
        self.clock = clock
        self.kinematics = ArmKinematics.from_urdf()
        self.solver = WdlsSolver(self.kinematics)
        """The loop's solver. Solvers reuse work buffers, so planning (on the caller's
        thread) has one of its own."""
        self.planning_solver = WdlsSolver(self.kinematics)
        self.limit_margin_rad = math.radians(config.soft_limit_margin_deg)
        self.limits = make_limits(config, self.kinematics)
        gain = np.array(config.position_gain)
        self.site = SiteClearance(site or SiteConfig(), config.collision, self.kinematics)
        """The arm in its site: the collision model, the tool where it is believed."""
        self.supervisor = Supervisor(
            HoldController(gain),
            TeleopController(config.deadman_s),
            assist_config=config.assist,
            clearance=make_guard(self.site),
        )
        self.hardware = CanHardware(bus, config, clock)
        self.manager = ControlManager(self.hardware, self.supervisor, self.limits)
        self.runner = FixedRateRunner(
            config.loop_rate_hz, clock=clock, realtime_priority=config.realtime_priority
        )
        self.cameras = cameras
        self._cameras = None if cameras is None else (Camera(cameras.left), Camera(cameras.right))
        self._thread: threading.Thread | None = None
        self.streams: dict[str, SourceStream] = {}

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self, streams: bool = True) -> None:
        """The loop's thread, and the camera streams unless ``streams`` is False (the
        loop process leaves them to the station)."""
        # Other threads of this process must hand the GIL to the loop within its period.
        sys.setswitchinterval(min(sys.getswitchinterval(), self.runner.period))
        self._thread = threading.Thread(target=self.runner.run, args=(self.manager.cycle,))
        self._thread.start()
        if streams:
            self.streams = open_streams(self.config, self.cameras)

    def close(self) -> None:
        """Stop the loop and the camera streams, then close the bus it was given; again
        is nothing."""
        self.runner.stop()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for stream in self.streams.values():
            stream.close()
        self.hardware.close()

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- state --------------------------------------------------------------------------------
    @property
    def state(self) -> ArmState | None:
        return self.manager.state

    @property
    def fault(self) -> Fault | None:
        return self.supervisor.fault

    @property
    def activity(self) -> Activity:
        return self.supervisor.activity

    def view(self) -> Backend:
        """What a state snapshot is read from: in one process, the backend itself, live."""
        return self

    def loop_health(self) -> tuple[str, str | None]:
        """Whether the control loop runs ("running", "gone") and why not; in one process
        it runs as long as this object does."""
        return "running", None

    def tcp_pose(self) -> np.ndarray | None:
        state = self.state
        return None if state is None else self.kinematics.fk(state.q)

    def wait(self, predicate: Callable[[Backend], bool], timeout: float) -> bool:
        return wait_until(lambda: predicate(self), timeout)

    # -- operations -----------------------------------------------------------------------------
    def enable(self, timeout: float = 3.0) -> bool:
        """Reset the controller if it is latched, enable it; True once ENABLED."""
        with self.manager.lock:
            self.supervisor.enable()
        return self.wait(lambda b: not b.supervisor.enable_pending, timeout) and (
            self.fault is None
        )

    def stop(self, reason: str = "stop") -> None:
        with self.manager.lock:
            self.supervisor.stop(reason)
            self.manager.send_requests()  # the controller's HOLD now, not at the next cycle

    def estop(self) -> None:
        with self.manager.lock:
            self.supervisor.estop()
            self.manager.send_requests()  # at once, not at the next cycle

    def set_mode(self, mode: Mode) -> None:
        with self.manager.lock:
            self.supervisor.set_mode(mode)

    def set_tool_possession(self, holding_tool: bool) -> None:
        with self.manager.lock:
            self.supervisor.set_tool_possession(holding_tool)
            if holding_tool:
                self.site.hold()
            elif self.state is not None:  # put down where the arm is
                self.site.put_down(self.state.q)

    def teleop(
        self,
        velocities: tuple[float, ...],
        jaw: ValveCommand = ValveCommand.STOP,
        tool: ValveCommand = ValveCommand.STOP,
    ) -> None:
        v = checked_teleop(velocities, self.kinematics)
        with self.manager.lock:
            self.supervisor.command_teleop(Demand(v, jaw, tool))

    def estimate(self, taps: Taps) -> PoseEstimate:
        """The pose from six taps with its uncertainty; refused when that is too large."""
        if self._cameras is None:
            raise NotReady("no camera calibration configured")
        return checked_pose(*self._cameras, taps, estimation_config(self.config))

    def target(self, estimate: PoseEstimate, holding_tool: bool | None = None) -> Target:
        holding = self.supervisor.holding_tool if holding_tool is None else holding_tool
        return make_target(estimate, holding, self.config.assist)

    def plan(self, target: Target) -> Plan:
        """A checked plan from where the arm is now; stored as the pending plan."""
        plan = plan_from_state(
            target,
            self.state,
            self.supervisor.mode,
            self.kinematics,
            self.planning_solver,
            self.limits,
            self.config,
            self.site,
        )
        with self.manager.lock:
            self.supervisor.store_plan(plan)
            self.site.grasp = grasp_point(plan.target, self.site)
        return plan

    def forget_plan(self) -> None:
        """Drop the pending plan (a running motion is not touched: Stop ends that)."""
        with self.manager.lock:
            self.supervisor.pending_plan = None

    def go(self) -> Plan:
        """Start the pending plan; refused unless the arm is still where it was planned."""
        with self.manager.lock:
            plan = self.supervisor.pending_plan
            if plan is None:
                raise NotReady("no pending plan: plan a target first")
            state = self.state
            drift = np.linalg.norm(
                self.kinematics.fk(state.q)[:3, 3] - plan.path.sample(0.0).pose[:3, 3]
            )
            if drift > ARM_AT_START_M:
                raise NotReady(
                    f"the arm moved {drift * 1000:.0f} mm since the plan was made: plan again"
                )
            controller = AssistController(
                path=plan.path,
                solver=self.solver,
                kinematics=self.kinematics,
                gain=np.array(self.config.position_gain),
                q_ref=state.q.copy(),
                settle_s=self.config.assist.settle_s,
                started=self.clock(),
            )
            self.supervisor.start_assist(controller)
            return plan
