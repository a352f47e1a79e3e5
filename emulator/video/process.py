"""The camera process: renders, encodes and serves the cameras away from the control loop.

Rendering and JPEG encoding take milliseconds of CPU per frame; done in the emulator's
process they would compete with its 1 kHz control loop for the GIL. So they run in a
child process (``spawn``: no forked locks or threads), which gets the plant's state from
the parent and serves the frames with `MjpegServer`.

The render factory contract
---------------------------
``render_factory_path`` names a function as ``"package.module:function"``. The child
imports it and calls it once::

    factory(config: dict) -> (camera_names: Sequence[str], render: Render)
    render(state: dict, camera_name: str) -> numpy.ndarray  # H x W x 3 uint8, BGR

``config`` is the picklable dict given to `CameraProcess.start`; ``state`` is the newest
dict given to `CameraProcess.publish` (the child's own copy). ``render`` is called from
one thread only, once per camera per frame, from the newest state; before the first
`publish` nothing is rendered. A render that raises skips that frame and is logged.

State crosses through one shared buffer (latest wins): `publish` pickles the state and
overwrites the buffer under a lock that the child holds only while copying it out, so
the parent never waits on the child's progress and nothing ever queues.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import logging
import multiprocessing
import os
import pickle
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from protocol import bus_token
from protocol.timing import go_normal

from .frames import LatestFrame
from .server import MjpegServer

log = logging.getLogger("uw3hil.emulator.video")

Render = Callable[[Mapping[str, Any], str], np.ndarray]
RenderFactory = Callable[[dict[str, Any]], tuple[Sequence[str], Render]]

# The child copies at most max_state_bytes under the lock (microseconds); the parent
# waits this long only if the child died holding it, then drops that one state.
_LOCK_WAIT_S = 0.002


class CameraProcessError(RuntimeError):
    """The camera process could not start: bad factory, port in use, child died."""


class _StateSlot:
    """One pickled state in shared memory, with a version number that counts writes."""

    def __init__(self, ctx: Any, capacity: int) -> None:
        self.capacity = capacity
        self.stuck = False  # parent side only
        self.lock = ctx.Lock()
        self.buffer = ctx.RawArray(ctypes.c_char, capacity)
        self.length = ctx.RawValue(ctypes.c_uint32, 0)
        self.version = ctx.RawValue(ctypes.c_uint64, 0)
        self.frames = ctx.RawValue(ctypes.c_uint64, 0)  # written by the child only

    def write(self, data: bytes) -> bool:
        # After one failed wait the lock is presumed lost with the child: stop waiting.
        if not self.lock.acquire(timeout=0.0 if self.stuck else _LOCK_WAIT_S):
            self.stuck = True
            return False
        self.stuck = False
        try:
            ctypes.memmove(self.buffer, data, len(data))
            self.length.value = len(data)
            self.version.value += 1
        finally:
            self.lock.release()
        return True

    def read(self, after_version: int) -> tuple[int, bytes] | None:
        if self.version.value == after_version:  # unlocked peek: a stale read just waits a tick
            return None
        if not self.lock.acquire(timeout=0.1):  # the parent died holding it: try next tick
            return None
        try:
            data = ctypes.string_at(ctypes.addressof(self.buffer), self.length.value)
            return self.version.value, data
        finally:
            self.lock.release()


def load_factory(path: str) -> RenderFactory:
    """Import ``"module:function"``; errors name the path and what is expected."""
    module_name, sep, attribute = path.partition(":")
    if not sep or not module_name or not attribute:
        raise CameraProcessError(f"render factory {path!r}: expected 'package.module:function'")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as exc:
        raise CameraProcessError(f"render factory {path!r} cannot be loaded: {exc}") from exc
    if not callable(factory):
        raise CameraProcessError(f"render factory {path!r} is not callable")
    return factory


def build_renderer(path: str, config: dict[str, Any]) -> tuple[list[str], Render]:
    """Load the factory and check what it returns against the contract above."""
    result = load_factory(path)(config)
    if not (isinstance(result, tuple) and len(result) == 2 and callable(result[1])):
        raise CameraProcessError(f"render factory {path!r} must return (camera_names, render)")
    names = [str(name) for name in result[0]]
    if not names or len(set(names)) != len(names):
        raise CameraProcessError(f"render factory {path!r}: camera names {names}: need 1+, unique")
    return names, result[1]


class CameraProcess:
    """The parent's handle on the camera process. ``publish`` costs microseconds."""

    def __init__(self, max_state_bytes: int = 64 * 1024, start_timeout_s: float = 30.0) -> None:
        self._ctx = multiprocessing.get_context("spawn")
        self._slot = _StateSlot(self._ctx, max_state_bytes)
        self.start_timeout_s = start_timeout_s
        self._process: multiprocessing.process.BaseProcess | None = None
        self._control: Connection | None = None
        self.port: int | None = None
        self.cameras: list[str] = []
        self.host = "127.0.0.1"
        self.dropped = 0  # states dropped because the lock stayed taken (child died)

    def start(
        self,
        render_factory_path: str,
        config: dict[str, Any],
        fps: float,
        jpeg_quality: int,
        host: str = "127.0.0.1",
        port: int = 0,
        max_frame_age_s: float | None = None,
    ) -> CameraProcess:
        """Spawn the child and wait until it serves; `port` and `cameras` are then set.

        ``max_frame_age_s``: the server does not stream a frame older than this. None (the
        rig's way): every newest frame is streamed, however late, so that a renderer that
        falls behind shows as late frames, which the backend and the page drop, and not as
        a stalled camera, which the backend would reconnect to.
        """
        if self._process is not None:
            raise RuntimeError("CameraProcess already started")
        if not 0 < fps <= 1000 or not 1 <= jpeg_quality <= 100:
            raise ValueError(f"fps {fps} must lie in (0, 1000], jpeg_quality in [1, 100]")
        # Duplex so that either side can poll the other's end: EOF means "it died".
        ours, theirs = self._ctx.Pipe(duplex=True)
        args = (self._slot, theirs, os.getpid(), render_factory_path, config)
        self._process = self._ctx.Process(
            target=_child_main,
            args=(*args, float(fps), int(jpeg_quality), host, port, max_frame_age_s),
            name="uw3hil-cameras",
            daemon=True,
        )
        self._process.start()
        theirs.close()  # so that our recv sees EOF if the child dies
        self._control = ours
        self.host = host
        message = self._wait_ready(ours)
        if message[0] != "ready":
            self.stop()
            raise CameraProcessError(f"camera process failed to start: {message[1]}")
        _, self.port, self.cameras = message
        return self

    def _wait_ready(self, conn: Connection) -> tuple:
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            try:
                if conn.poll(0.05):
                    return conn.recv()
            except EOFError:
                break
            if not self.alive:
                break
        if self._process is not None:
            self._process.join(0.5)  # a child that died has an exit code worth reporting
        code = None if self._process is None else self._process.exitcode
        return ("error", f"no answer from the child (exit code {code})")

    def publish(self, state: dict[str, Any]) -> bool:
        """Hand the newest state to the renderer; never blocks on the child.

        Returns False only if the state was dropped (the child died holding the lock).
        Raises ValueError if the pickled state exceeds ``max_state_bytes``.
        """
        data = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        if len(data) > self._slot.capacity:
            raise ValueError(
                f"camera state pickles to {len(data)} bytes; the limit is "
                f"max_state_bytes={self._slot.capacity}"
            )
        if self._slot.write(data):
            return True
        self.dropped += 1
        return False

    def stop(self, timeout: float = 5.0) -> int | None:
        """Ask the child to stop, then terminate and kill it if it does not; its exit code."""
        process = self._process
        if process is None:
            return None
        if self._control is not None:  # "stop" on a pipe no one else writes: never blocks
            with contextlib.suppress(OSError):
                self._control.send("stop")
        process.join(timeout)
        for escalate in (process.terminate, process.kill):
            if process.exitcode is not None:
                break
            escalate()
            process.join(1.0)
        if self._control is not None:
            self._control.close()
            self._control = None
        return process.exitcode

    def __enter__(self) -> CameraProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def alive(self) -> bool:
        """The child is running (asking also reaps it once it has exited)."""
        return self._process is not None and self._process.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    @property
    def frames_rendered(self) -> int:
        """Render ticks completed by the child (all cameras of one state count once)."""
        return self._slot.frames.value

    def url(self, camera: str, kind: str = "mjpg") -> str:
        if self.port is None:
            raise RuntimeError("CameraProcess not started")
        return f"http://{self.host}:{self.port}/cameras/{camera}.{kind}"


def _child_main(
    slot: _StateSlot,
    control: Connection,
    parent_pid: int,
    factory_path: str,
    config: dict[str, Any],
    fps: float,
    quality: int,
    host: str,
    port: int,
    max_frame_age_s: float | None,
) -> None:
    """The child: build the renderer, serve, render at ``fps`` until told or orphaned."""
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    go_normal()  # rendering is bulk work: it must not inherit the emulator's SCHED_FIFO
    # Ctrl-C reaches the whole process group; the parent decides when cameras stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    terminated = [False]  # a plain flag: a handler must not take locks the loop may hold
    signal.signal(signal.SIGTERM, lambda *_: terminated.__setitem__(0, True))
    try:
        names, render = build_renderer(factory_path, config)
        sources = {name: LatestFrame() for name in names}
        token = bus_token.ensure_token()  # the backend's camera client brings it
        server = MjpegServer(
            host, port, cameras=sources, max_frame_age_s=max_frame_age_s, token=token
        ).start()
    except Exception as exc:
        control.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    control.send(("ready", server.port, names))
    try:
        _render_loop(slot, control, terminated, parent_pid, render, sources, fps, quality)
    finally:
        for source in sources.values():
            source.close()
        server.stop()


def _render_loop(
    slot: _StateSlot,
    control: Connection,
    terminated: list[bool],
    parent_pid: int,
    render: Render,
    sources: dict[str, LatestFrame],
    fps: float,
    quality: int,
) -> None:
    import cv2  # the parent never needs OpenCV for the cameras

    params = [int(cv2.IMWRITE_JPEG_QUALITY), quality]
    period = 1.0 / fps
    version, state = 0, None
    failures: dict[str, int] = dict.fromkeys(sources, 0)
    deadline = time.monotonic()
    while not terminated[0]:
        if os.getppid() != parent_pid:  # orphaned, even if something else holds the pipe
            log.warning("camera process: parent gone, exiting")
            return
        update = slot.read(version)
        if update is not None:
            version, state = update[0], pickle.loads(update[1])
        if state is not None:
            capture_time = time.time()  # one instant for all cameras: a synchronised rig
            for name, source in sources.items():
                try:
                    ok, jpeg = cv2.imencode(".jpg", render(state, name), params)
                    if not ok:
                        raise ValueError("cv2.imencode refused the image")
                except Exception:
                    failures[name] += 1
                    if failures[name] == 1:  # once per camera: a broken renderer would flood
                        log.exception("camera %s: render failed (further failures counted)", name)
                    continue
                source.publish(jpeg.tobytes(), capture_time)
            slot.frames.value += 1
        deadline += period
        delay = deadline - time.monotonic()
        if delay < 0:  # overran: start a fresh schedule rather than bursting to catch up
            deadline = time.monotonic()
            delay = 0.0
        # Sleep on the pipe: "stop" from the parent, or EOF when it dies, wakes us at once.
        if control.poll(delay):
            with contextlib.suppress(EOFError, OSError):
                control.recv()
            return
