"""The emulator's section of the rig configuration (``[emulator]`` in rig.toml)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from protocol.codec import feedback_period_s, slow_period_s
from protocol.config import PerJoint, Section, per_joint

from .render.underwater import UnderwaterLook
from .video.config import VideoConfig
from .world.config import SceneConfig


class Hydraulics(Section):
    """Per-joint hydraulic velocity loop (joint 1 .. N_JOINTS)."""

    tau_s: PerJoint = per_joint(
        "emulator.hydraulics.tau_s",
        "first-order lag time constant of each joint's velocity loop, s",
    )
    accel_limit_rad_s2: PerJoint = per_joint(
        "emulator.hydraulics.accel_limit_rad_s2", "acceleration saturation of each joint, rad/s^2"
    )
    deadband: float = Field(
        0.02, ge=0.0, le=0.2, description="valve deadband as a fraction of the joint's max speed"
    )

    @model_validator(mode="after")
    def _positive(self) -> Hydraulics:
        for name in ("tau_s", "accel_limit_rad_s2"):
            values = getattr(self, name)
            if any(not 0.005 <= v <= 100.0 for v in values):
                raise ValueError(f"{name} entries must lie in [0.005, 100], got {values}")
        return self


class Resolver(Section):
    bits: int = Field(18, ge=10, le=24, description="resolver resolution, bits per turn")
    noise_rad: float = Field(
        1e-5, ge=0.0, le=1e-2, description="standard deviation of position noise, rad"
    )
    seed: int | None = Field(None, description="seed of the noise generator; none = random")


class Gripper(Section):
    jaw_speed_m_s: float = Field(0.05, gt=0.0, le=0.5, description="jaw opening/closing speed, m/s")
    jaw_initial_opening_m: float = Field(0.0, ge=0.0, le=0.1, description="jaw opening at boot, m")
    tool_stroke_s: float = Field(
        2.0, gt=0.05, le=30.0, description="time for the gripping tool to open or close fully, s"
    )
    tool_initial_opening: float = Field(
        1.0, ge=0.0, le=1.0, description="gripping-tool opening at boot, 0 closed .. 1 open"
    )


class HarnessConfig(Section):
    """The test-harness endpoint (simulation truth for HIL scripts; never the backend)."""

    enabled: bool = Field(True, description="serve the harness endpoint at all")
    host: str = Field("127.0.0.1", description="address it binds; loopback, unauthenticated")
    port: int = Field(8091, ge=0, le=65535, description="TCP port; 0 = any free")


class EmulatorConfig(Section):
    internal_rate_hz: float = Field(
        1000.0,
        ge=500.0,
        le=5000.0,
        description="physics rate: the plant is integrated in steps of 1 / this, Hz",
    )
    loop: Literal["scheduled", "per_cycle"] = Field(
        "scheduled",
        description="scheduled: wake at the feedback rate and at once for what must not"
        " wait, integrating the physics up to each wake-up; per_cycle: wake for every"
        " physics step (costs a core's half; for comparison)",
    )
    lateness_tolerance_s: float = Field(
        0.002,
        ge=0.0001,
        le=0.05,
        description="a wake-up later than its deadline by more than this counts in"
        " UW3_Heartbeat.LoopOverruns (scheduled loop), s",
    )
    # The DBC states the frames' cycle times (GenMsgCycleTime); these default to them, and
    # are settings only to run the controller faster or slower than its contract on purpose.
    feedback_rate_hz: float = Field(
        default_factory=lambda: 1.0 / feedback_period_s(),
        ge=10.0,
        le=200.0,
        description="rate of the feedback and status frames, Hz (default: the DBC's)",
    )
    slow_rate_hz: float = Field(
        default_factory=lambda: 1.0 / slow_period_s(),
        ge=1.0,
        le=50.0,
        description="rate of the heartbeat and rx-error frames, Hz (default: the DBC's)",
    )
    watchdog_timeout_s: float = Field(
        0.1, ge=0.02, le=1.0, description="longest gap between valid velocity commands, s"
    )
    stop_ramp_s: float = Field(
        0.2, ge=0.0, le=2.0, description="ramp to zero velocity on watchdog, disable, hold, s"
    )
    estop_ramp_s: float = Field(0.05, ge=0.0, le=1.0, description="ramp to zero on e-stop, s")
    boot_time_s: float = Field(0.2, ge=0.0, le=60.0, description="time spent in BOOT, s")
    overrun_fault_s: float = Field(
        0.5, ge=0.05, le=10.0, description="a single loop stall this long latches FAULT, s"
    )
    realtime_priority: int = Field(
        10, ge=0, le=99, description="SCHED_FIFO priority of the control loop; 0 = normal"
    )
    e2e_max_delta: int = Field(
        3, ge=1, le=14, description="largest alive-counter step accepted (gaps = lost frames)"
    )
    e2e_resync_s: float = Field(
        1.0, ge=0.1, le=60.0, description="silence after which a cyclic ID starts a new sequence, s"
    )
    e2e_window: int = Field(
        10, ge=2, le=100, description="frames of a command ID the stream supervision looks back on"
    )
    e2e_max_window_errors: int = Field(
        2,
        ge=1,
        le=99,
        description="repeated or out-of-sequence frames tolerated in that window while enabled;"
        " one more latches FAULT (COMMAND_SEQUENCE)",
    )
    limit_flag_margin_rad: float = Field(
        1e-3, ge=0.0, le=0.05, description="a joint this close to a hard stop is flagged, rad"
    )
    initial_positions_deg: PerJoint = per_joint(
        "emulator.initial_positions_deg", "joint angles at boot, deg"
    )
    faults: list[str] = Field(
        default_factory=list, description="faults to inject, as `uw3hil emulator --fault` specs"
    )
    hydraulics: Hydraulics = Hydraulics()
    resolver: Resolver = Resolver()
    gripper: Gripper = Gripper()
    scene: SceneConfig = SceneConfig()
    video: VideoConfig = VideoConfig()
    look: UnderwaterLook = UnderwaterLook()
    harness: HarnessConfig = HarnessConfig()

    @model_validator(mode="after")
    def _supervision_fits_its_window(self) -> EmulatorConfig:
        if self.e2e_max_window_errors >= self.e2e_window:
            raise ValueError(
                f"e2e_max_window_errors ({self.e2e_max_window_errors}) must be below"
                f" e2e_window ({self.e2e_window}), or the supervision could never trip"
            )
        return self
