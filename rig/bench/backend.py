"""The backend's figures for `uw3hil bench`: IK and estimation speed in this process, and
the control loop's timing and an assisted motion against the emulator in its own process
over the remote bus."""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from backend.app import Backend
from backend.config import BackendConfig
from backend.control.supervisor import Activity, Mode
from backend.ik.bench import bench_solve, bench_step
from backend.kinematics import axis_angle_error
from backend.vision.bench import bench_checked, bench_estimate, bench_refined, bench_uncertainty
from protocol.bus import open_bus
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.timing import FixedRateRunner, realtime

from ..processes import remote_rig
from ..scenes import DEFAULT_OBJECT, as_taps, ideal_taps
from . import gc_pause


def _progress(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


def numeric_figures() -> dict:
    _progress("IK step, IK solve (200 random reachable poses), estimation")
    solve_us, success = bench_solve()
    return {
        "ik_step_us_p50": round(bench_step(), 1),
        "ik_solve_us_p50": round(solve_us, 1),
        "ik_solve_success_rate": success,
        "estimate_us_p50": round(bench_estimate(), 1),
        "estimate_uncertainty_us_p50": round(bench_uncertainty(), 1),
        "estimate_refined_ms_p50": round(bench_refined(), 2),
        "estimate_checked_ms_p50": round(bench_checked(), 2),
    }


def rig_config(**overrides) -> BackendConfig:
    """The backend section of the rig configuration, as the rig would run it, without
    the camera streams (these rigs run no cameras; the video figures come apart)."""
    config = load_section("backend", BackendConfig)
    streams = config.streams.model_copy(update={"enabled": False})
    return config.model_copy(update={"streams": streams, **overrides})


def _backend(rig, config: BackendConfig, cameras: Cameras | None = None) -> Backend:
    backend = Backend(open_bus(rig.interface, rig.channel), config, cameras)
    return backend


JOG = (0.0, 0.0, 0.0, 0.0, 0.0, 0.05)  # the wrist roll, slowly: a jog the guard measures
JOG_PERIOD_S = 0.05


def control_jitter_ms_p99(
    rate_hz: float, seconds: float, jogging: bool = False, guarded: bool = True
) -> float:
    """p99 of the backend loop's wake-up lateness, holding the enabled arm, or with
    ``jogging`` tele-operating it, with the clearance guard measuring every cycle unless
    not ``guarded`` (the same jog without it: the guard's cost is the difference)."""
    with remote_rig() as rig:
        config = rig_config(loop_rate_hz=rate_hz)
        backend = _backend(rig, config)
        backend.runner = FixedRateRunner(
            rate_hz, window_s=seconds + 10, realtime_priority=config.realtime_priority
        )
        backend.start()
        try:
            if not backend.enable(timeout=5.0):
                raise RuntimeError(f"cannot enable: {backend.fault}")
            if not guarded:
                backend.supervisor.clearance = None
            first = backend.runner.stats.cycles
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                if jogging:
                    backend.teleop(JOG)
                time.sleep(JOG_PERIOD_S)
            samples = backend.runner.stats.samples()[first:]
        finally:
            backend.close()
    return float(np.percentile(samples, 99)) * 1000


def assist_figures() -> dict:
    """One assisted motion from ideal taps to the eq. 6 goal of the default object."""
    cameras = load_section("cameras", Cameras)
    raw = ideal_taps(cameras, DEFAULT_OBJECT)
    taps = as_taps(raw)
    with remote_rig() as rig:
        backend = _backend(rig, rig_config(), cameras)
        backend.start()
        try:
            if not backend.enable(timeout=5.0):
                raise RuntimeError(f"cannot enable: {backend.fault}")
            backend.set_mode(Mode.ASSIST)
            target = backend.target(backend.estimate(taps), holding_tool=False)
            plan = backend.plan(target)
            _progress(f"assisted motion, {plan.duration_s:.1f} s planned")
            backend.go()
            assist = backend.supervisor.assist
            backend.wait(lambda b: b.activity == Activity.HOLD or b.fault, plan.duration_s + 30)
            if backend.fault:
                raise RuntimeError(f"the assisted motion faulted: {backend.fault}")
            tcp, goal = backend.tcp_pose(), target.goal
        finally:
            backend.close()
    rotation = np.linalg.norm(axis_angle_error(goal[:3, :3], tcp[:3, :3]))
    return {
        "assist_final_pos_err_mm": round(float(np.linalg.norm(tcp[:3, 3] - goal[:3, 3])) * 1e3, 3),
        "assist_final_rot_err_deg": round(math.degrees(float(rotation)), 4),
        "assist_max_track_err_mm": round(assist.max_tracking_error_m * 1e3, 2),
        "assist_duration_s": round(plan.duration_s, 2),
    }


def gc_figures() -> dict:
    """The collector's full sweep in a process with a built backend, before and after its
    start-up objects are frozen (as every rig process does): one probe process, one run."""
    _progress("garbage collector's full sweep, before and after the start-up freeze")
    probe = gc_pause.run_probe()
    return {
        "gc_full_sweep_ms_unfrozen": probe["full_sweep_ms_before"],
        "gc_full_sweep_ms_frozen": probe["full_sweep_ms_after"],
        "gc_swept_objects_unfrozen": probe["swept_before"],
        "gc_swept_objects_frozen": probe["swept_after"],
    }


def backend_figures(jitter_seconds: float = 5.0) -> dict:
    figures = numeric_figures() | gc_figures()
    # The backend runs in this process here, so the process runs as `uw3hil backend`
    # does: wholly at real-time priority, or an ordinary thread holding the GIL holds
    # the loop back. Ordinary again after it, before the page's Chromium is started.
    with realtime(BackendConfig().realtime_priority, "the bench's backend"):
        for rate in (100, 500):
            _progress(f"control loop at {rate} Hz with the emulator running")
            figures[f"control_period_jitter_ms_p99_{rate}hz"] = round(
                control_jitter_ms_p99(rate, jitter_seconds), 3
            )
        # Tele-operating: the clearance guard measures every cycle; the same jog without
        # it in the same run shows what it costs the loop.
        _progress("control loop at 100 Hz jogging, with and without the clearance guard")
        for name, guarded in (("jogging", True), ("jogging_unguarded", False)):
            figures[f"control_period_jitter_ms_p99_100hz_{name}"] = round(
                control_jitter_ms_p99(100, jitter_seconds, jogging=True, guarded=guarded), 3
            )
        figures |= assist_figures()
    return figures
