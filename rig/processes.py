"""The one way to start the rig's programs as separate OS processes.

`uw3hil sim`, `bench`, `faults`, `run` and the tests all go through `start_rig`: the
loopback bus server where the bus is one, the emulator (with or without its cameras), and
the backend with its API, each `python -m rig NAME` in a session of its own, started in
that order and each waited for until it answers, with one set of timeouts. `stop_rig`
stops them in the reverse order, waiting for each, so a node leaves the bus before the
bus server goes.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Protocol

from protocol import bus_token
from protocol.bus import open_bus
from protocol.client import UW3Client
from protocol.messages import ControllerState

log = logging.getLogger("uw3hil.rig")

# Generous, because a cold start on a busy two-core machine imports OpenCV and SciPy
# slowly; a healthy machine is up in a few seconds.
BUS_TIMEOUT_S = 60.0
CONTROLLER_TIMEOUT_S = 120.0
API_TIMEOUT_S = 180.0
STOP_TIMEOUT_S = 15.0

TOLERANT_SETTINGS = {"UW3HIL_BACKEND__FEEDBACK_JITTER_BUDGET_S": "0.2"}
"""The rig's only setting for a machine shared with other work, for runs whose subject is
not the backend's stale-feedback limit (the scripted task, the page's functions, fault
cases that measure something else): a stalled scheduler then costs a late frame, not a
latched fault. The benchmarks, the soak and the stale-limit cases run with the configured
values."""


class RigError(RuntimeError):
    """A program of the rig did not come up (the message says which, with its log)."""


class Observer(Protocol):
    """Told as the rig comes up (a run recording is one)."""

    def child_started(self, child: subprocess.Popen) -> None: ...

    def start_can(self) -> None: ...


@dataclass(frozen=True)
class ApiToken:
    name: str
    role: str
    token: str = field(default_factory=lambda: secrets.token_hex(16), repr=False)

    def toml(self) -> str:
        return f'{{name = "{self.name}", role = "{self.role}", token = "{self.token}"}}'


def make_tokens(*roles: tuple[str, str]) -> dict[str, ApiToken]:
    """Fresh random tokens, one per (name, role)."""
    return {name: ApiToken(name, role) for name, role in roles}


def tokens_setting(tokens: Mapping[str, ApiToken]) -> dict[str, str]:
    """The environment override that makes ``tokens`` the backend's only tokens."""
    return {"UW3HIL_BACKEND__API__TOKENS": "[" + ", ".join(t.toml() for t in tokens.values()) + "]"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(
    *args: str,
    quiet: bool = False,
    env: Mapping[str, str] | None = None,
    log: IO[bytes] | None = None,
    cwd: Path | None = None,
) -> subprocess.Popen:
    """``python -m rig ARGS`` in its own session, so a Ctrl-C reaches only its parent;
    ``env`` adds to this process's environment; output to ``log``, nowhere if ``quiet``,
    else to this process's."""
    out = log if log is not None else (subprocess.DEVNULL if quiet else None)
    return subprocess.Popen(
        [sys.executable, "-m", "rig", *(["-q"] if quiet else []), *args],
        stdout=out,
        stderr=subprocess.STDOUT if log is not None else out,
        stdin=subprocess.DEVNULL,
        cwd=cwd,
        start_new_session=True,
        env=None if env is None else os.environ | dict(env),
    )


def stop_all(children: list[subprocess.Popen], timeout: float = STOP_TIMEOUT_S) -> None:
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
                raise RigError(f"CAN bus {channel} did not come up") from None
            time.sleep(0.1)


def wait_for_controller(interface: str, channel: str, timeout: float) -> bool:
    """True once the controller reports a state past BOOT."""
    with UW3Client(open_bus(interface, channel)) as client:
        return client.wait_for(
            lambda c: c.status is not None and c.status.state != ControllerState.BOOT, timeout
        )


def _get_json(url: str) -> object | None:
    with (
        contextlib.suppress(OSError, ValueError),
        urllib.request.urlopen(url, timeout=2.0) as response,
    ):
        if response.status == 200:
            return json.load(response)
    return None


def _answers(url: str) -> bool:
    """Whether a server answers at ``url`` at all: 200, or an error status it sent (the
    API's health is 503 while the arm's link is down, and the server is up all the same)."""
    try:
        with urllib.request.urlopen(url, timeout=2.0):
            return True
    except urllib.error.HTTPError:
        return True
    except (OSError, ValueError):
        return False


def wait_for_http(url: str, children: list[subprocess.Popen], timeout: float) -> None:
    """Until a server answers at ``url``; RigError if a child dies or time runs out first."""
    deadline = time.monotonic() + timeout
    while True:
        if _answers(url):
            return
        if any(c.poll() is not None for c in children):
            raise RigError(f"a child exited before {url} answered")
        if time.monotonic() > deadline:
            raise RigError(f"{url} did not answer within {timeout:g} s")
        time.sleep(0.1)


@dataclass
class RigOptions:
    """What to start and how. Ports left at 0 are free loopback ports."""

    interface: str = "remote"
    channel: str | None = None
    """None: a loopback bus server of the rig's own (`remote`) on a free port."""
    emulator: bool = True
    video: bool = False
    harness: bool = True
    """The emulator's test harness (simulation truth); the rig waits on it when there."""
    backend: bool = False
    emulator_args: tuple[str, ...] = ()
    config: str | None = None
    settings: Mapping[str, str] = field(default_factory=dict)
    """Configuration overrides for every child (``UW3HIL_SECTION__KEY``)."""
    tokens: Mapping[str, ApiToken] | None = None
    """The backend's only tokens; None: its configured ones."""
    workdir: Path | None = None
    """The children's working directory (the audit and trials databases land there) and
    their logs, ``NAME.log``; None: this directory, logs to this process's output."""
    quiet: bool = True
    api_port: int = 0
    video_port: int = 0
    harness_port: int = 0


@dataclass
class Rig:
    """A running rig: its programs by name and where to reach them."""

    interface: str
    channel: str
    processes: dict[str, subprocess.Popen] = field(default_factory=dict)
    api_url: str | None = None
    video_url: str | None = None
    """Base URL of the camera streams (``/cameras/left.mjpg`` ...), None without video."""
    harness_url: str | None = None
    tokens: Mapping[str, ApiToken] = field(default_factory=dict)
    workdir: Path | None = None
    startup_s: float = 0.0
    starters: dict[str, Callable[[], None]] = field(default_factory=dict)
    """How to start each program again, as it was (`restart`)."""

    @property
    def children(self) -> list[subprocess.Popen]:
        return list(self.processes.values())

    @property
    def bus_server(self) -> subprocess.Popen | None:
        return self.processes.get("bus")

    @property
    def emulator(self) -> subprocess.Popen | None:
        return self.processes.get("emulator")

    @property
    def backend(self) -> subprocess.Popen | None:
        return self.processes.get("backend")

    def open_client(self) -> UW3Client:
        return UW3Client(open_bus(self.interface, self.channel))

    def kill_emulator(self) -> None:
        if self.emulator is not None and self.emulator.poll() is None:
            self.emulator.kill()
            self.emulator.wait()

    def restart(self, name: str) -> None:
        """Start ``name`` again, as it was first started (it must have exited); the other
        programs find it again on their own (protocol/resilient_bus.py)."""
        if self.processes[name].poll() is None:
            raise RigError(f"{name} is still running")
        self.starters[name]()

    def dead(self) -> list[str]:
        """The programs that have exited."""
        return [name for name, p in self.processes.items() if p.poll() is not None]

    def page_url(self, name: str) -> str:
        return f"{self.api_url}/#token={self.tokens[name].token}"

    def ws_url(self) -> str:
        return f"ws{self.api_url.removeprefix('http')}/api/v1/ws"

    def truth(self) -> dict:
        """The emulator's simulation truth (its test harness)."""
        truth = _get_json(f"{self.harness_url}/truth")
        if not isinstance(truth, dict):
            raise RigError(f"the harness at {self.harness_url} did not answer")
        return truth

    def log_tail(self, lines: int = 40) -> str:
        """The last lines of each child's log (with a work directory)."""
        if self.workdir is None:
            return ""
        parts = []
        for name in self.processes:
            path = self.workdir / f"{name}.log"
            with contextlib.suppress(OSError):
                tail = path.read_text(errors="replace").splitlines()[-lines:]
                parts.append(f"--- {name}.log\n" + "\n".join(tail))
        return "\n".join(parts)


def _backend_settings(options: RigOptions, rig: Rig) -> dict[str, str]:
    settings = dict(tokens_setting(options.tokens) if options.tokens else {})
    if options.workdir is not None:
        settings["UW3HIL_BACKEND__API__AUDIT_DB"] = json.dumps(str(options.workdir / "audit.db"))
        settings["UW3HIL_BACKEND__TRIALS__DB"] = json.dumps(str(options.workdir / "trials.db"))
    if rig.video_url:
        for name in ("left", "right"):
            url = json.dumps(f"{rig.video_url}/cameras/{name}.mjpg")
            settings[f"UW3HIL_BACKEND__STREAMS__{name.upper()}"] = url
    else:
        settings["UW3HIL_BACKEND__STREAMS__ENABLED"] = "false"
    return settings | dict(options.settings)


class _Starter:
    """Starts the programs of one rig in order; `rig.processes` holds what runs."""

    def __init__(self, options: RigOptions, observer: Observer | None) -> None:
        self.options, self.observer = options, observer
        channel = options.channel or f"ws://127.0.0.1:{free_port()}/"
        self.rig = Rig(options.interface, channel, workdir=options.workdir)
        self.bus_args = ("-i", options.interface, "-c", channel)
        self.config_args = ("--config", options.config) if options.config else ()

    def spawn(self, name: str, *args: str, env: Mapping[str, str] | None = None) -> None:
        options = self.options
        env = {**options.settings, **(env or {})}
        if options.workdir is None:
            child = spawn(name, *args, quiet=options.quiet, env=env)
        else:
            with (options.workdir / f"{name}.log").open("ab") as log:
                child = spawn(name, *args, env=env, log=log, cwd=options.workdir)
        self.rig.processes[name] = child
        if self.observer is not None:
            self.observer.child_started(child)

    def bus(self) -> None:
        rig = self.rig
        if rig.interface != "remote" or not rig.channel.startswith("ws://127.0.0.1:"):
            return  # SocketCAN, or a bus server somebody else runs
        port = rig.channel.rstrip("/").rsplit(":", 1)[-1]
        bus_token.ensure_token()  # before anyone looks for it: the server and every node
        self.spawn("bus", "--port", port)
        wait_for_bus(rig.interface, rig.channel, rig.children, BUS_TIMEOUT_S)
        rig.starters["bus"] = self.bus

    def emulator(self) -> None:
        options, rig = self.options, self.rig
        args = [*self.bus_args, *self.config_args]
        if options.harness:
            harness_port = options.harness_port or free_port()
            rig.harness_url = f"http://127.0.0.1:{harness_port}"
            args += ["--harness-port", str(harness_port)]
        if options.video:
            video_port = options.video_port or free_port()
            rig.video_url = f"http://127.0.0.1:{video_port}"
            args += ["--video-port", str(video_port)]
        else:
            args.append("--no-video")
        self.spawn("emulator", *args, *options.emulator_args)
        # Up once its controller reports past BOOT on the bus (its test harness answers
        # earlier, while the cameras start), and its harness answers where it has one.
        if not wait_for_controller(rig.interface, rig.channel, CONTROLLER_TIMEOUT_S):
            raise RigError(f"the emulator did not come up on {rig.channel}")
        if rig.harness_url is not None:
            wait_for_http(f"{rig.harness_url}/truth", rig.children, CONTROLLER_TIMEOUT_S)
        if self.observer is not None and "emulator" not in rig.starters:
            self.observer.start_can()  # once: a restarted emulator is on the same recording
        rig.starters["emulator"] = self.emulator

    def backend(self) -> None:
        options, rig = self.options, self.rig
        api_port = options.api_port or free_port()
        rig.api_url, rig.tokens = f"http://127.0.0.1:{api_port}", options.tokens or {}
        args = (*self.bus_args, *self.config_args, "--api-port", str(api_port))
        self.spawn("backend", *args, env=_backend_settings(options, rig))
        wait_for_http(f"{rig.api_url}/api/v1/health", rig.children, API_TIMEOUT_S)
        rig.starters["backend"] = self.backend


def start_rig(options: RigOptions, observer: Observer | None = None) -> Rig:
    """Start what ``options`` asks for and wait until each part answers; on failure,
    stop what was started and raise `RigError` with the children's log tails."""
    if options.workdir is not None:
        options.workdir.mkdir(parents=True, exist_ok=True)
    starter, started = _Starter(options, observer), time.monotonic()
    try:
        starter.bus()
        if options.emulator:
            starter.emulator()
        if options.backend:
            starter.backend()
    except BaseException as exc:
        tail = starter.rig.log_tail(15)
        stop_rig(starter.rig)
        if isinstance(exc, RigError) and tail:
            raise RigError(f"{exc}\n{tail}") from None
        raise
    starter.rig.startup_s = round(time.monotonic() - started, 1)
    return starter.rig


def stop_rig(rig: Rig) -> None:
    """Every program, in the reverse order of their start, each waited for."""
    stop_all(rig.children)


@contextlib.contextmanager
def running_rig(options: RigOptions, observer: Observer | None = None) -> Iterator[Rig]:
    """`start_rig` for a block; stopped on exit."""
    rig = start_rig(options, observer)
    try:
        yield rig
    finally:
        stop_rig(rig)


def remote_rig(
    emulator_args: tuple[str, ...] = (),
    with_emulator: bool = True,
    quiet: bool = True,
    video: bool = False,
) -> contextlib.AbstractContextManager[Rig]:
    """`uw3hil bus` and `uw3hil emulator` over the remote bus, on ports of their own; the
    cameras only with ``video`` (the renderer is the costliest part of the rig)."""
    return running_rig(
        RigOptions(emulator=with_emulator, video=video, emulator_args=emulator_args, quiet=quiet)
    )


RIG_START_ATTEMPTS = 2  # a cold start on a busy machine can outlast the launcher's waits


@contextlib.contextmanager
def running_sim(
    workdir: Path, tokens: dict[str, ApiToken], settings: dict[str, str] | None = None
) -> Iterator[Rig]:
    """The whole rig as `uw3hil sim` starts it (bus server, emulator with both cameras,
    backend with the API and the page), through the same launcher, on free loopback ports,
    with ``tokens`` as its only tokens, working in ``workdir`` (its logs and databases land
    there, nothing in the source tree). ``settings``: configuration overrides
    (``UW3HIL_SECTION__KEY``); none by default, so what is measured is the rig as shipped."""
    options = RigOptions(
        video=True, backend=True, tokens=tokens, settings=settings or {}, workdir=workdir
    )
    for attempt in range(1, RIG_START_ATTEMPTS + 1):
        try:
            rig = start_rig(options)
            break
        except RigError:
            if attempt == RIG_START_ATTEMPTS:
                raise
            log.warning("the rig did not come up (logs in %s); trying again", workdir)
    try:
        yield rig
    finally:
        stop_rig(rig)
