"""Camera-streaming figures (a benchmark, never a test assertion).

    python -m emulator.video.bench [--seconds 3] [--clients 2]

Prints one JSON object:

- ``publish_us_p50`` / ``_p99``: `CameraProcess.publish` of a typical plant state;
- ``mjpeg_fps_per_client`` / ``mjpeg_mb_s_total``: pre-encoded 640x480 JPEGs published
  as fast as the server takes them, read by ``--clients`` `CameraStream` readers;
- ``process_fps`` and ``latency_ms_p50``: a `CameraProcess` rendering and encoding the
  test card at 30 fps for two cameras, and capture -> receipt time through HTTP.

`testcard_factory` doubles as a stand-in renderer until the real scene is wired in.
"""

from __future__ import annotations

import argparse
import contextlib
import http.client
import json
import statistics
import sys
import threading
import time
from collections.abc import Mapping
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from protocol.messages import N_JOINTS

from .frames import LatestFrame
from .process import CameraProcess, Render
from .server import MjpegServer

TYPICAL_STATE = {
    "t": 12.345,
    "q": [0.3] * N_JOINTS,  # its size is what counts here
    "jaw_m": 0.04,
    "tool_opening": 1.0,
    "objects": {"cable": [1.3, 0.05, -0.6, 0.0, 0.0, 0.0, 1.0]},
}


def testcard_factory(config: dict[str, Any]) -> tuple[list[str], Render]:
    """Two cameras showing a moving square and the state's time (follows the contract)."""
    import cv2

    width, height = int(config.get("width", 640)), int(config.get("height", 480))
    names = list(config.get("cameras", ["left", "right"]))
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), np.uint8), (0, 0), 3)

    def render(state: Mapping[str, Any], camera: str) -> np.ndarray:
        image = base.copy()
        t = float(state.get("t", 0.0))
        x = int((0.5 + 0.4 * np.sin(t)) * (width - 80))
        cv2.rectangle(image, (x, height // 2 - 40), (x + 80, height // 2 + 40), (0, 200, 255), -1)
        cv2.putText(image, f"{camera} {t:8.3f}", (20, 40), 0, 1.0, (255, 255, 255), 2)
        return image

    return names, render


def bench_publish(n: int = 10_000) -> tuple[float, float]:
    """Median and p99 of one `publish` call, microseconds (no child needed to write)."""
    cameras = CameraProcess()
    times = []
    for i in range(n):
        state = {**TYPICAL_STATE, "t": i * 0.001}
        start = time.perf_counter_ns()
        cameras.publish(state)
        times.append(time.perf_counter_ns() - start)
    times.sort()
    return times[n // 2] / 1e3, times[int(n * 0.99)] / 1e3


def bench_mjpeg(seconds: float, clients: int) -> dict[str, float]:
    """Frames per second each client receives when the producer never waits."""
    _, render = testcard_factory({})
    import cv2

    jpegs = [
        cv2.imencode(".jpg", render({"t": i * 0.1}, "left"), [cv2.IMWRITE_JPEG_QUALITY, 80])[
            1
        ].tobytes()
        for i in range(16)
    ]
    source = LatestFrame()
    stop = threading.Event()

    def produce() -> None:
        i = 0
        while not stop.is_set():
            source.publish(jpegs[i % len(jpegs)])
            i += 1
            time.sleep(0)  # yield only: offer frames as fast as the server can send them

    with MjpegServer(cameras={"left": source}) as server:
        producer = threading.Thread(target=produce, daemon=True)
        producer.start()
        readers = [_Reader(server.url("left")) for _ in range(clients)]
        time.sleep(0.5)
        start = [r.frames for r in readers]
        time.sleep(seconds)
        counts = [r.frames - c for r, c in zip(readers, start, strict=True)]
        published = source.sequence
        for r in readers:
            r.close()
        stop.set()
        producer.join()
    size = statistics.mean(len(j) for j in jpegs)
    return {
        "jpeg_kb": round(size / 1024, 1),
        "mjpeg_fps_per_client": round(statistics.mean(counts) / seconds, 1),
        "mjpeg_mb_s_total": round(sum(counts) * size / seconds / 1e6, 1),
        "frames_offered": published,
    }


def bench_process(seconds: float) -> dict[str, float]:
    """A real child rendering the test card at 30 fps for two cameras, read over HTTP."""
    with CameraProcess() as cameras:
        cameras.start(f"{__name__}:testcard_factory", {}, fps=30, jpeg_quality=80)
        reader = _Reader(cameras.url("left"))
        t0, deadline = time.monotonic(), time.monotonic() + seconds
        while time.monotonic() < deadline:
            cameras.publish({**TYPICAL_STATE, "t": time.monotonic() - t0})
            time.sleep(0.01)  # a 100 Hz plant publishing its state
        frames = cameras.frames_rendered
        reader.close()
        latencies = reader.latencies
    return {
        "process_fps": round(frames / seconds, 1),
        "latency_ms_p50": round(1e3 * statistics.median(latencies), 2) if latencies else -1,
    }


class _Reader:
    """A bare MJPEG reader on a thread: counts parts, notes capture -> receipt latency.

    Not the backend's `CameraStream`: the emulator never imports the backend.
    """

    def __init__(self, url: str) -> None:
        parts = urlsplit(url)
        self._conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=5)
        self._conn.request("GET", parts.path)
        self._response = self._conn.getresponse()
        self.frames = 0
        self.latencies: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        fp = self._response
        with contextlib.suppress(OSError, ValueError, http.client.HTTPException):
            while not self._stop.is_set():
                fp.readline()  # the delimiter line
                headers = {}
                while (line := fp.readline()) not in (b"\r\n", b""):
                    key, _, value = line.decode("latin-1").partition(":")
                    headers[key.strip().lower()] = value.strip()
                if not line:
                    return
                fp.read(int(headers["content-length"]) + 2)
                self.latencies.append(time.time() - float(headers["x-timestamp"]))
                self.frames += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._conn.close()
        self._response.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="length of each run, s")
    parser.add_argument("--clients", type=int, default=2, help="MJPEG readers at once")
    args = parser.parse_args(argv)
    p50, p99 = bench_publish()
    figures = {"publish_us_p50": round(p50, 2), "publish_us_p99": round(p99, 2)}
    figures.update(bench_mjpeg(args.seconds, args.clients))
    figures.update(bench_process(args.seconds))
    print(json.dumps(figures))  # a CLI entry point: printing is its job
    return 0


if __name__ == "__main__":
    sys.exit(main())
