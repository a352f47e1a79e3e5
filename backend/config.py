"""The backend's section of the rig configuration (``[backend]`` in rig.toml)."""

from __future__ import annotations

import hashlib
from datetime import datetime
from typing import Literal

from pydantic import Field, field_validator, model_validator

from protocol.camera_sources import EMULATOR_SOURCES, source_kind
from protocol.cameras import Cameras
from protocol.config import PerJoint, Section, per_joint


class PlannerConfig(Section):
    average_speed_m_s: float = Field(
        0.08, gt=0.0, le=0.5, description="v-bar of the paper: average TCP speed of a path, m/s"
    )
    average_rate_deg_s: float = Field(
        6.0, gt=0.0, le=60.0, description="average TCP turn rate of a path, deg/s"
    )
    min_duration_s: float = Field(1.0, ge=0.1, le=30.0, description="shortest path, s")
    check_step_s: float = Field(
        0.02, ge=0.002, le=0.1, description="time step of the pre-motion check, s"
    )
    max_check_error_mm: float = Field(
        5.0, gt=0.0, le=100.0, description="largest IK tracking error the check allows, mm"
    )
    min_sigma: float = Field(
        0.02, ge=0.0, le=0.5, description="closest approach to a singularity allowed (sigma_min)"
    )


class AssistConfig(Section):
    approach_offset_mm: float = Field(
        150.0, ge=0.0, le=1000.0, description="T_O of eq. 5: stand-off before the object, mm"
    )
    tool_length_mm: float = Field(
        300.0, ge=0.0, le=2000.0, description="T_tool of eq. 5: the gripping tool's length, mm"
    )
    max_tracking_error_mm: float = Field(
        60.0, gt=0.0, le=500.0, description="a larger TCP tracking error aborts the motion, mm"
    )
    settle_s: float = Field(
        1.5, ge=0.0, le=10.0, description="time held on the goal before the motion is done, s"
    )
    goal_tolerance_mm: float = Field(2.0, gt=0.0, le=50.0, description="done within this, mm")
    goal_tolerance_deg: float = Field(0.5, gt=0.0, le=10.0, description="and this, deg")


class EstimationSettings(Section):
    """The touch estimate's noise model and the refusals it gives (docs/assistance.md)."""

    tap_sigma_px: float = Field(
        1.5,
        gt=0.0,
        le=20.0,
        description="standard deviation of each tap coordinate's error, px of the raw image",
    )
    min_sign_margin_sigma: float = Field(
        3.0,
        ge=0.0,
        le=10.0,
        description="an axis's direction counts as decided when, in a view that votes, its "
        "tap lies this many standard deviations of the offset's noise from T along it",
    )
    min_plane_angle_sigma: float = Field(
        3.0,
        ge=0.0,
        le=10.0,
        description="the angle at which an axis's two planes meet must be this many standard "
        "deviations of its noise (below it the axis is too near the cameras' common plane)",
    )
    max_rotation_bound_deg: float = Field(
        25.0,
        gt=0.0,
        le=180.0,
        description="an estimate whose axis is uncertain to more than this (95 %) is refused",
    )
    refine: bool = Field(
        True,
        description="refine the estimate over all the taps by least squares (false: the "
        "paper's estimate, eqs. 1-4, with its uncertainty)",
    )


class StreamsConfig(Section):
    """The camera streams the backend reads (the emulator's, or the ROV's cameras). Each
    camera's source is ``[cameras.<side>] source``; ``left`` and ``right`` here override it
    for the backend alone (the rig's launcher points them at the emulator it started)."""

    enabled: bool = Field(False, description="read the camera streams at all")
    left: str | None = Field(
        None,
        max_length=2048,
        description="camera 1's source for the backend, overriding [cameras.left] source",
    )
    right: str | None = Field(
        None,
        max_length=2048,
        description="camera 2's source for the backend, overriding [cameras.right] source",
    )
    stall_timeout_s: float = Field(
        1.0, ge=0.2, le=10.0, description="no new frame this long: the stream is stalled, s"
    )
    max_frame_age_s: float = Field(
        0.5,
        gt=0.0,
        le=10.0,
        description="a frame older than this since capture is neither relayed nor shown, s",
    )
    jpeg_quality: int = Field(
        85,
        ge=30,
        le=100,
        description="JPEG quality of the frames of a decoded source (RTSP, RTP, V4L2), %; "
        "an MJPEG source's frames are relayed as they come",
    )

    @field_validator("left", "right")
    @classmethod
    def _known_source(cls, source: str | None) -> str | None:
        if source is not None:
            source_kind(source)
        return source

    def source(self, name: str, cameras: Cameras | None = None) -> str:
        """Camera ``name``'s source: this override, else its ``[cameras]`` source, else the
        emulator's stream on its default port."""
        override = getattr(self, name)
        configured = None if cameras is None else getattr(cameras, name).source
        return override or configured or EMULATOR_SOURCES[name]


class ApiToken(Section):
    """One bearer token: who holds it and what it may do (docs/api.md). The secret is
    given as its SHA-256 (``token_sha256``, what `uw3hil token new` prints) or, for
    local runs, as itself (``token``)."""

    name: str = Field(min_length=1, max_length=64, description="who holds it, as audited")
    role: Literal["viewer", "operator", "system"] = Field(description="what it may do")
    token: str | None = Field(
        None, min_length=16, max_length=256, description="the secret itself (local runs)"
    )
    token_sha256: str | None = Field(
        None, pattern=r"^[0-9a-f]{64}$", description="the secret's SHA-256, hex (deployments)"
    )
    expires: datetime | None = Field(
        None, description="the token is refused from then on (TOML date-time with offset)"
    )

    @model_validator(mode="after")
    def _one_secret(self) -> ApiToken:
        if (self.token is None) == (self.token_sha256 is None):
            raise ValueError(f"token {self.name!r}: give exactly one of token, token_sha256")
        if self.expires is not None and self.expires.tzinfo is None:
            raise ValueError(
                f"token {self.name!r}: expires needs a UTC offset, e.g. 2027-01-31T00:00:00Z"
            )
        return self

    def digest(self) -> str:
        """The secret's SHA-256, hex, however it was given."""
        if self.token_sha256 is not None:
            return self.token_sha256
        assert self.token is not None
        return hashlib.sha256(self.token.encode("utf-8")).hexdigest()


class ApiConfig(Section):
    """The operator station's HTTP and WebSocket server (docs/api.md)."""

    enabled: bool = Field(True, description="serve the API and the page at all")
    host: str = Field(
        "127.0.0.1", description="address to bind; loopback unless exposed on purpose"
    )
    port: int = Field(8080, ge=1, le=65535, description="HTTP port of the API and the page")
    tokens: list[ApiToken] = Field(
        default_factory=list, description="bearer tokens; none are shipped in the repository"
    )
    tokens_file: str | None = Field(
        None, description="a TOML file with more [[tokens]] (a mounted secret, say)"
    )
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="WebSocket Origin values accepted besides the bound address's own"
        " (needed when bound to 0.0.0.0 or reached through a proxy or a name)",
    )
    ws_max_connections: int = Field(
        32, ge=1, le=1024, description="WebSocket connections the station takes at once"
    )
    ws_max_connections_per_token: int = Field(
        8, ge=1, le=1024, description="WebSocket connections one token may have at once"
    )
    max_connections: int = Field(
        128,
        ge=8,
        le=4096,
        description="HTTP and WebSocket connections uvicorn serves at once; more get 503",
    )
    state_rate_hz: float = Field(25.0, ge=1.0, le=100.0, description="state push rate, Hz")
    max_body_bytes: int = Field(
        64 * 1024,
        ge=1024,
        le=16 * 1024 * 1024,
        description="larger request bodies are refused (413) before anything reads them,"
        " bytes; stop and e-stop ignore their bodies whatever the size",
    )
    ws_max_message_bytes: int = Field(
        4096, ge=256, le=65536, description="larger WebSocket messages are refused, bytes"
    )
    ws_max_messages_per_s: float = Field(
        100.0,
        ge=5.0,
        le=10000.0,
        description="messages a WebSocket client may send per second (a second's worth may"
        " come at once); more are dropped, except stop and e-stop, and a client that keeps"
        " it up for another second is disconnected (1008), 1/s",
    )
    handover_timeout_s: float = Field(
        10.0, ge=1.0, le=300.0, description="an unanswered hand-over request is granted after, s"
    )
    audit_db: str = Field("uw3hil-audit.sqlite3", description="SQLite file of the audit log")
    audit_retention_days: float | None = Field(
        365.0,
        gt=0.0,
        description="audit rows older than this are deleted at start-up, days (none: kept"
        " for ever); the hash chain stays checkable",
    )
    frontend_dir: str | None = Field(None, description="the page's files; none = frontend/")


class TrialsConfig(Section):
    """The record of task runs for the paper's Table 3 and Figure 12 (docs/trials.md)."""

    db: str = Field(
        "uw3hil-trials.sqlite3",
        description="SQLite file of the trial records, relative to the working directory",
    )


class CollisionConfig(Section):
    """How far the arm keeps from the site and from itself (docs/collision.md)."""

    min_clearance_mm: float = Field(
        30.0, ge=0.0, le=500.0, description="a planned path closer than this to anything is refused"
    )
    self_clearance_mm: float = Field(
        20.0, ge=0.0, le=500.0, description="... and closer than this between two arm solids"
    )
    slowdown_clearance_mm: float = Field(
        150.0, gt=0.0, le=2000.0, description="tele-operation toward an obstacle slows from here"
    )
    stop_clearance_mm: float = Field(
        20.0, ge=0.0, le=500.0, description="... and is stopped here (backing out stays allowed)"
    )
    self_stop_clearance_mm: float = Field(
        10.0, ge=0.0, le=500.0, description="two arm solids: tele-operation stops here ..."
    )
    self_slowdown_clearance_mm: float = Field(
        30.0, gt=0.0, le=2000.0, description="... having slowed from here"
    )
    lookahead_s: float = Field(
        0.1, gt=0.0, le=1.0, description="the clearance is judged where the motion will be then"
    )
    creep_scale: float = Field(
        0.05,
        gt=0.0,
        le=1.0,
        description="an approach slows to no less than this share of its command until it "
        "reaches the stop distance, and there stops",
    )
    exempt_radius_mm: float = Field(
        80.0,
        ge=0.0,
        le=1000.0,
        description="around the planned grasp, the object approached "
        "may come closer than the margins",
    )

    @model_validator(mode="after")
    def _ordered(self) -> CollisionConfig:
        for stop, slow in (("stop", "slowdown"), ("self_stop", "self_slowdown")):
            a, b = getattr(self, f"{stop}_clearance_mm"), getattr(self, f"{slow}_clearance_mm")
            if a >= b:
                raise ValueError(
                    f"{stop}_clearance_mm ({a}) must be below {slow}_clearance_mm ({b})"
                )
        return self


class LoopConfig(Section):
    """The control loop as a process of its own and the station's link to it
    (docs/control-loop.md)."""

    socket: str | None = Field(
        None,
        description="Unix-domain socket of the loop's IPC; none = a fresh private directory"
        " per `uw3hil backend` run",
    )
    publish_rate_hz: float = Field(
        50.0, ge=5.0, le=200.0, description="state snapshots the loop sends the station, Hz"
    )
    loop_timeout_s: float = Field(
        0.25,
        ge=0.05,
        le=5.0,
        description="no snapshot from a connected loop this long: the station calls it gone"
        " (a dead one is noticed at once by its closed socket), s",
    )
    station_timeout_s: float = Field(
        1.0,
        ge=0.1,
        le=10.0,
        description="no heartbeat from the station this long: the loop stops any motion and"
        " holds (a dead station is noticed at once by its closed socket), s",
    )
    stop_confirm_timeout_s: float = Field(
        0.1,
        ge=0.01,
        le=1.0,
        description="a stop the loop has not confirmed within this escalates to an e-stop"
        " the station sends on the bus itself, s",
    )
    command_timeout_s: float = Field(
        1.0, ge=0.1, le=10.0, description="other commands without the loop's answer fail, s"
    )
    station_realtime_priority: int = Field(
        5,
        ge=0,
        le=99,
        description="SCHED_FIFO priority of the station process where allowed; below the"
        " loop's (and the bus's), so the loop always runs first, and above ordinary work, so"
        " a busy machine does not delay a stop through the page; 0 = normal",
    )


class BackendConfig(Section):
    loop_rate_hz: float = Field(100.0, ge=10.0, le=500.0, description="control loop rate, Hz")
    feedback_jitter_budget_s: float = Field(
        0.03,
        ge=0.005,
        le=2.0,
        description="how late joint feedback may be beyond its DBC cycle time before it is "
        "a fault, s (docs/control-loop.md: the budget)",
    )
    deadman_s: float = Field(
        0.3, ge=0.05, le=2.0, description="a tele-operation command is valid this long, s"
    )
    position_gain: PerJoint = per_joint(
        "backend.position_gain",
        "Kp of the external position loop v = qdot_ref + Kp (q_ref - q), 1/s",
    )
    deadband_compensation: float = Field(
        0.02, ge=0.0, le=0.2, description="valve deadband to compensate, fraction of max speed"
    )
    soft_limit_margin_deg: float = Field(
        2.0, ge=0.0, le=20.0, description="soft joint limits lie this far inside the URDF's, deg"
    )
    soft_limit_gain: float = Field(
        1.0, gt=0.0, le=20.0, description="speed toward a soft limit <= gain x distance, 1/s"
    )
    accel_limit_rad_s2: PerJoint = per_joint(
        "backend.accel_limit_rad_s2", "largest change of the commanded joint velocity, rad/s^2"
    )
    realtime_priority: int = Field(
        10, ge=0, le=99, description="SCHED_FIFO priority of the loop where allowed; 0 = normal"
    )
    streams: StreamsConfig = StreamsConfig()
    api: ApiConfig = ApiConfig()
    planner: PlannerConfig = PlannerConfig()
    assist: AssistConfig = AssistConfig()
    estimation: EstimationSettings = EstimationSettings()
    collision: CollisionConfig = CollisionConfig()
    trials: TrialsConfig = TrialsConfig()
    loop: LoopConfig = LoopConfig()
    cameras: Cameras | None = Field(
        None, description="the calibration the backend believes; none = the rig's [cameras]"
    )

    @model_validator(mode="after")
    def _positive_lists(self) -> BackendConfig:
        for name in ("position_gain", "accel_limit_rad_s2"):
            values = getattr(self, name)
            if any(not 0.0 < v <= 100.0 for v in values):
                raise ValueError(f"{name} entries must lie in (0, 100], got {values}")
        return self
