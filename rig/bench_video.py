"""The camera figures for `uw3hil bench`: both streams read by the backend's camera
client from a real emulator process (rendering in its camera process)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from backend.vision.stream import CameraStream
from protocol.messages import Heartbeat

from .processes import remote_rig

CAMERAS = ("left", "right")


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process and its children that still run, s."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        this, parent = int(stat.parent.name), int(fields[1])
        if this == pid or parent == pid:
            total += (int(fields[11]) + int(fields[12])) / tick
    return total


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
            start_cpu, start = _cpu_seconds(rig.emulator.pid), time.monotonic()
            latencies.clear()
            jitter.clear()
            client.wait_for(lambda c: False, seconds)
            span = time.monotonic() - start
            cpu = (_cpu_seconds(rig.emulator.pid) - start_cpu) / span * 100
            fps = {
                s.name: round((s.frames_received - f0) / span, 1)
                for s, f0 in zip(streams, start_frames, strict=True)
            }
            heartbeat = client.get(Heartbeat)
        finally:
            for stream in streams:
                stream.close()
            client.bus.shutdown()
    return {
        "video_fps": fps,
        "video_latency_ms_p95": round(float(np.percentile(latencies, 95)) * 1000, 2),
        "video_cpu_percent": round(cpu, 1),
        "emulator_cycle_jitter_ms_p99_streaming": round(float(np.median(jitter)) * 1000, 3),
        "emulator_cycle_jitter_ms_p99_streaming_worst_window": round(max(jitter) * 1000, 3),
        "emulator_loop_overruns_streaming": heartbeat.loop_overruns if heartbeat else None,
    }
