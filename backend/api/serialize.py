"""The backend's objects as the JSON the API sends (docs/api.md): SI units, finite numbers
or null, nothing the page has to compute with camera geometry."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from protocol.can_errors import ErrorState

from ..assist import Plan, Target
from ..control.supervisor import Activity
from ..vision import Camera, PoseEstimate, PoseUncertainty
from .overlays import cone_outline, ellipsoid_outline, frame_pixels, project_points

if TYPE_CHECKING:
    from ..app import Backend
    from ..control.hardware import ArmState

SIDES = ("left", "right")
PREVIEW_STEP_S = 0.1


def finite(value: float, digits: int = 6) -> float | None:
    return round(float(value), digits) if math.isfinite(value) else None


def vector(values: Any, digits: int = 6) -> list[float | None]:
    return [finite(v, digits) for v in np.asarray(values, dtype=float).ravel()]


def pose_out(pose: np.ndarray) -> dict:
    return {
        "position_m": vector(pose[:3, 3]),
        "quaternion_xyzw": vector(Rotation.from_matrix(pose[:3, :3]).as_quat()),
    }


def target_out(target: Target, cameras: tuple[Camera, Camera]) -> dict:
    estimate = target.estimate
    overlay = {
        side: {
            "object": frame_pixels(camera, estimate.pose),
            "goal": frame_pixels(camera, target.goal),
            **uncertainty_pixels(camera, estimate),
        }
        for side, camera in zip(SIDES, cameras, strict=True)
    }
    return {
        "position_m": vector(estimate.position),
        "rotation": [vector(row) for row in estimate.rotation],
        "quaternion_xyzw": vector(Rotation.from_matrix(estimate.rotation).as_quat()),
        "ray_gap_mm": finite(estimate.ray_gap_m * 1000, 3),
        "plane_angle_x_deg": finite(math.degrees(estimate.plane_angle_x_rad), 3),
        "plane_angle_y_deg": finite(math.degrees(estimate.plane_angle_y_rad), 3),
        "kept": estimate.kept,
        "holding_tool": target.holding_tool,
        "offset_mm": finite(target.offset_m * 1000, 3),
        "goal": pose_out(target.goal),
        "uncertainty": uncertainty_out(estimate.uncertainty),
        "overlay": overlay,
    }


def uncertainty_out(u: PoseUncertainty | None) -> dict | None:
    if u is None:
        return None
    return {
        "tap_sigma_px": finite(u.tap_sigma_px, 3),
        "position_95_mm": vector(u.position_95_m * 1000, 3),
        "position_95_axes": [vector(column) for column in u.position_95_axes.T],
        "rotation_95_deg": vector(np.degrees(u.axis_95_rad), 3),
        "position_cov_m2": [vector(row, 12) for row in u.position_cov_m2],
        "rotation_cov_rad2": [vector(row, 12) for row in u.rotation_cov_rad2],
        "sign_margin_px": {
            axis: vector(margins, 2) for axis, margins in zip("xy", u.sign_margin_px, strict=True)
        },
    }


def uncertainty_pixels(camera: Camera, estimate: PoseEstimate) -> dict:
    """The 95 % position ellipsoid and the axes' 95 % cones in one view (none without an
    uncertainty)."""
    u = estimate.uncertainty
    if u is None:
        return {"ellipse": None, "cones": None}
    cones = {
        axis: cone_outline(camera, estimate.position, estimate.rotation[:, i], u.axis_95_rad[i])
        for i, axis in enumerate("xyz")
    }
    return {
        "ellipse": ellipsoid_outline(camera, estimate.position, u.position_cov_m2),
        "cones": cones,
    }


def preview_out(plan: Plan, cameras: tuple[Camera, Camera]) -> dict:
    samples = plan.path.samples(PREVIEW_STEP_S)
    if len(samples) > 2 and round(samples[-2].t, 3) == round(samples[-1].t, 3):
        del samples[-2]  # the grid's last sample would round onto the end's time
    points = np.array([s.pose[:3, 3] for s in samples])
    return {
        "duration_s": finite(plan.duration_s, 3),
        "samples": [{"t_s": finite(s.t, 3), "position_m": vector(s.pose[:3, 3])} for s in samples],
        "path": {
            side: project_points(cam, points) for side, cam in zip(SIDES, cameras, strict=True)
        },
        "min_sigma": finite(plan.check.min_sigma, 4),
        "max_check_error_mm": finite(plan.check.max_error_m * 1000, 3),
        "goal": pose_out(plan.target.goal),
    }


def joints_out(backend: Backend) -> list[dict]:
    kin, limits, state = backend.kinematics, backend.limits, backend.state
    status = state.status if state is not None else None
    joints = []
    for i, name in enumerate(kin.names):
        at_limit = status is not None and (status.at_min[i] or status.at_max[i])
        joints.append(
            {
                "name": name,
                "position_rad": None if state is None else finite(state.q[i]),
                "velocity_rad_s": None if state is None else finite(state.qdot[i]),
                "lower_rad": finite(kin.lower[i]),
                "upper_rad": finite(kin.upper[i]),
                "soft_lower_rad": finite(limits.soft_lower[i]),
                "soft_upper_rad": finite(limits.soft_upper[i]),
                "max_velocity_rad_s": finite(kin.velocity_limits[i]),
                "at_limit": bool(at_limit),
            }
        )
    return joints


def controller_out(backend: Backend) -> dict | None:
    state = backend.state
    status = state.status if state is not None else None
    if status is None:
        return None
    return {
        "state": status.state.name,
        "mode": status.mode.name,
        "fault_code": status.fault_code.name,
        "last_request": status.last_request.name,
        "request_result": status.request_result.name,
        "rejected_frames": {
            k.name.lower(): n for k, n in backend.hardware.client.rx_errors.items()
        },
    }


def gripper_out(backend: Backend) -> dict | None:
    state = backend.state
    gripper = state.gripper if state is not None else None
    if gripper is None:
        return None
    return {
        "jaw_opening_m": finite(gripper.jaw_opening_m, 5),
        "jaw_state": gripper.jaw_state.name,
        "tool_opening": finite(gripper.tool_opening, 3),
        "tool_state": gripper.tool_state.name,
    }


def link_out(backend: Backend) -> dict:
    """The CAN link: fresh feedback or not, and the CAN controller's error state (its
    state word and the error frames seen); BUS-OFF is a link that is down."""
    status, _ = backend.loop_health()
    if status != "running":
        return {
            "status": "down",
            "feedback_age_ms": None,
            "detail": f"the control loop is {status}",
            **bus_out(None),
        }
    state = backend.state
    bus = bus_out(state)
    if state is not None and state.bus.state == ErrorState.BUS_OFF:
        age = state.feedback_age_s
        return {
            "status": "down",
            "feedback_age_ms": finite(max(0.0, age) * 1000, 1),
            "detail": "the CAN controller is BUS-OFF, no frame goes out"
            + (f" (last: {state.bus.detail})" if state.bus.detail else ""),
            **bus,
        }
    if state is None or not math.isfinite(state.feedback_age_s):
        return {"status": "down", "feedback_age_ms": None, "detail": "no feedback yet", **bus}
    return {
        "status": "ok" if state.valid else "stale",
        "feedback_age_ms": finite(max(0.0, state.feedback_age_s) * 1000, 1),
        "detail": None if state.fault is None else state.fault.text,
        **bus,
    }


def bus_out(state: ArmState | None) -> dict:
    """The error state's fields of the link (unknown without a running loop)."""
    if state is None:
        return {"bus_state": None, "error_frames": None, "tx_errors": None, "rx_errors": None}
    bus = state.bus
    return {
        "bus_state": bus.state.value,
        "error_frames": bus.error_frames,
        "tx_errors": bus.tx_errors,
        "rx_errors": bus.rx_errors,
    }


def motion_out(backend: Backend) -> dict | None:
    supervisor = backend.supervisor
    assist = supervisor.assist
    if supervisor.activity != Activity.ASSIST or assist is None:
        return None
    now = backend.clock()
    return {
        "progress": finite(assist.progress(now), 3),
        "elapsed_s": finite(now - assist.started, 2),
        "duration_s": finite(assist.path.duration, 2),
        "tracking_error_mm": finite(assist.tracking_error_m * 1000, 1),
    }


def result_out(backend: Backend) -> dict | None:
    result = backend.supervisor.last_result
    if result is None:
        return None
    return {
        "reached": result.reached,
        "position_error_mm": finite(result.position_error_m * 1000, 2),
        "rotation_error_deg": finite(math.degrees(result.rotation_error_rad), 3),
        "max_tracking_error_mm": finite(result.max_tracking_error_m * 1000, 1),
    }


def cameras_status_out(backend: Backend) -> dict:
    """Each camera's stream: its status, its newest frame's age (since capture, as the
    source stamps it) and sequence, where that capture time came from (``camera``: the
    source's own stamp; ``receipt``: when the backend had it) and the source's kind."""
    out = {}
    now = time.time()
    for side in SIDES:
        stream = backend.streams.get(side)
        frame = stream.latest() if stream is not None else None
        out[side] = {
            "status": stream.status if stream is not None else "off",
            "age_ms": None if frame is None else finite((now - frame.capture_time) * 1000, 1),
            "sequence": None if frame is None else frame.sequence,
            "time_source": None if frame is None else frame.time_source,
            "source_kind": None if stream is None else stream.kind,
        }
    return out


def loop_out(backend: Backend) -> dict:
    """The loop's health and its wake-up lateness over its window (1 s of cycles):
    p50, p99 and the largest, ms; and the oldest its joint feedback has been at a cycle
    since the feedback first came (the longest gap it saw), ms."""
    stats = backend.runner.stats
    samples = stats.samples()  # a copy: the loop thread appends while this reads
    status, detail = backend.loop_health()

    def ms(q: float) -> float | None:
        return finite(np.percentile(samples, q) * 1000, 3) if samples else None

    return {
        "status": status,
        "detail": detail,
        "rate_hz": backend.config.loop_rate_hz,
        "jitter_ms_p50": ms(50),
        "jitter_ms_p99": ms(99),
        "jitter_ms_max": ms(100),
        "overruns": stats.overruns,
        "cycles": stats.cycles,
        "feedback_age_ms_max": finite(backend.hardware.feedback_age_max_s * 1000, 1),
    }


def events_out(backend: Backend, last: int | None = None) -> list[dict]:
    events = list(backend.supervisor.events)
    if last is not None:
        events = events[-last:]
    return [
        {
            "time_s": finite(e.time, 3),
            "kind": e.kind.value,
            "text": e.text,
            "code": None if e.code is None else e.code.value,
        }
        for e in events
    ]
