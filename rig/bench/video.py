"""The camera figures for `uw3hil bench`: both streams read by the backend's camera
client from a real emulator process (rendering in its camera process).

``video_cpu_percent`` is the camera process's CPU (100 % = one core) while both cameras
stream: what rendering, encoding and serving cost; the emulator's own process is
reported beside it (``emulator_cpu_percent_streaming``)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from backend.vision.stream import CameraStream
from protocol.messages import Heartbeat

from ..processes import remote_rig

CAMERAS = ("left", "right")


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of one process (all its threads), s; 0 if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _camera_pid(emulator_pid: int) -> int | None:
    """The emulator's camera process: its spawned child (not multiprocessing's tracker)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat.parent / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if parent == emulator_pid and b"spawn_main" in cmdline:
            return int(stat.parent.name)
    return None


def video_figures(seconds: float = 8.0) -> dict:
    print("bench: both camera streams, read by the backend's client", file=sys.stderr)
    latencies: list[float] = []
    with remote_rig(video=True) as rig:
        streams = [CameraStream(f"{rig.video_url}/cameras/{name}.mjpg", name) for name in CAMERAS]
        client = rig.open_client()
        jitter: list[float] = []
        client.listeners.append(
            lambda frame, now: (
                jitter.append(frame.signals["CycleJitterP99"])
                if frame.name == "UW3_Heartbeat"
                else None
            )
        )
        try:
            for stream in streams:
                stream.listeners.append(
                    lambda f: latencies.append(f.received_time - f.capture_time)
                )
            deadline = time.monotonic() + 10
            while any(s.status != "live" for s in streams) and time.monotonic() < deadline:
                client.poll(0.05)
            start_frames = [s.frames_received for s in streams]
            camera = _camera_pid(rig.emulator.pid)
            if camera is None:
                raise RuntimeError("the emulator has no camera process")
            start = time.monotonic()
            start_cpu = _cpu_seconds(camera), _cpu_seconds(rig.emulator.pid)
            latencies.clear()
            jitter.clear()
            client.wait_for(lambda c: False, seconds)
            span = time.monotonic() - start
            cpu = (_cpu_seconds(camera) - start_cpu[0]) / span * 100
            emulator_cpu = (_cpu_seconds(rig.emulator.pid) - start_cpu[1]) / span * 100
            fps = {
                s.name: round((s.frames_received - f0) / span, 1)
                for s, f0 in zip(streams, start_frames, strict=True)
            }
            heartbeat = client.get(Heartbeat)
        finally:
            for stream in streams:
                stream.close()
            client.close()
    return {
        "video_fps": fps,
        "video_latency_ms_p95": round(float(np.percentile(latencies, 95)) * 1000, 2),
        "video_cpu_percent": round(cpu, 1),  # the camera process alone: render, encode, serve
        "emulator_cpu_percent_streaming": round(emulator_cpu, 1),
        "emulator_cycle_jitter_ms_p99_streaming": round(float(np.median(jitter)) * 1000, 3),
        "emulator_cycle_jitter_ms_p99_streaming_worst_window": round(max(jitter) * 1000, 3),
        "emulator_loop_overruns_streaming": heartbeat.loop_overruns if heartbeat else None,
    }
