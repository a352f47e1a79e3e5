"""Starting the rig's programs as separate OS processes, for `sim`, `bench` and tests."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field

from protocol.bus import open_bus
from protocol.client import UW3Client
from protocol.messages import ControllerState


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(*args: str, quiet: bool = False, env: dict[str, str] | None = None) -> subprocess.Popen:
    """``python -m rig ARGS`` in its own session, so a Ctrl-C reaches only its parent;
    ``env`` adds to this process's environment."""
    out = subprocess.DEVNULL if quiet else None
    return subprocess.Popen(
        [sys.executable, "-m", "rig", *(["-q"] if quiet else []), *args],
        stdout=out,
        stderr=out,
        start_new_session=True,
        env=None if env is None else os.environ | env,
    )


def stop_all(children: list[subprocess.Popen], timeout: float = 5.0) -> None:
    """SIGTERM each child in the reverse order of their start, waiting for each (SIGKILL
    after ``timeout``): a node closes its bus connection before the bus server it
    talks over goes away, so it shuts down cleanly instead of failing on a dead socket."""
    for child in reversed(children):
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
        try:
            child.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def wait_for_bus(
    interface: str, channel: str, children: list[subprocess.Popen], timeout: float
) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            open_bus(interface, channel).shutdown()
            return
        except Exception:
            dead = [c for c in children if c.poll() is not None]
            if dead or time.monotonic() > deadline:
                raise RuntimeError(f"CAN bus {channel} did not come up") from None
            time.sleep(0.1)


def wait_for_controller(interface: str, channel: str, timeout: float) -> bool:
    """True once the controller reports a state past BOOT."""
    bus = open_bus(interface, channel)
    try:
        return UW3Client(bus).wait_for(
            lambda c: c.status is not None and c.status.state != ControllerState.BOOT, timeout
        )
    finally:
        bus.shutdown()


def wait_for_http(url: str, children: list[subprocess.Popen], timeout: float) -> None:
    """Until ``url`` answers 200; RuntimeError if a child dies or time runs out first."""
    deadline = time.monotonic() + timeout
    while True:
        with contextlib.suppress(OSError), urllib.request.urlopen(url, timeout=1.0) as response:
            if response.status == 200:
                return
        if any(c.poll() is not None for c in children):
            raise RuntimeError(f"a child exited before {url} answered")
        if time.monotonic() > deadline:
            raise RuntimeError(f"{url} did not answer within {timeout:g} s")
        time.sleep(0.1)


@dataclass
class Rig:
    """A bus server and an emulator on a loopback port of their own."""

    interface: str
    channel: str
    bus_server: subprocess.Popen | None
    emulator: subprocess.Popen | None
    children: list[subprocess.Popen] = field(default_factory=list)
    video_url: str | None = None
    """Base URL of the camera streams (``/cameras/left.mjpg`` ...), None without video."""
    harness_url: str | None = None

    def open_client(self) -> UW3Client:
        return UW3Client(open_bus(self.interface, self.channel))

    def kill_emulator(self) -> None:
        if self.emulator is not None and self.emulator.poll() is None:
            self.emulator.kill()
            self.emulator.wait()


@contextlib.contextmanager
def remote_rig(
    emulator_args: tuple[str, ...] = (),
    with_emulator: bool = True,
    quiet: bool = True,
    video: bool = False,
) -> Iterator[Rig]:
    """`uw3hil bus` and `uw3hil emulator` as separate processes over the remote bus, on
    ports of their own; the cameras only with ``video`` (they cost a third of a core)."""
    port = free_port()
    channel = f"ws://127.0.0.1:{port}/"
    children = [spawn("bus", "--port", str(port), quiet=quiet)]
    rig = Rig("remote", channel, children[0], None, children)
    harness_port = free_port()
    rig.harness_url = f"http://127.0.0.1:{harness_port}"
    extra = ["--harness-port", str(harness_port)]
    if video:
        video_port = free_port()
        rig.video_url = f"http://127.0.0.1:{video_port}"
        extra += ["--video-port", str(video_port)]
    else:
        extra.append("--no-video")
    try:
        wait_for_bus("remote", channel, children, timeout=15)
        if with_emulator:
            rig.emulator = spawn(
                "emulator", "-i", "remote", "-c", channel, *extra, *emulator_args, quiet=quiet
            )
            children.append(rig.emulator)
            if not wait_for_controller("remote", channel, timeout=20):
                raise RuntimeError("the emulator did not report its status")
        yield rig
    finally:
        stop_all(children)
