"""Shared fixtures: in-process buses on channels of their own, so tests never meet."""

from __future__ import annotations

import itertools
import os
import threading
from pathlib import Path

import can
import pytest

from protocol.timing import wait_until

_channels = itertools.count()


@pytest.fixture
def virtual_pair():
    """Two python-can virtual buses on one fresh channel, shut down afterwards."""
    channel = f"test-{next(_channels)}"
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


LEFTOVER_GRACE_S = 5.0


@pytest.fixture(scope="module", autouse=True)
def nothing_left_running():
    """Each test module cleans up after itself: the threads and child processes it
    started are gone when it ends. A rig left running would load the machine and starve
    the real-time loops of every later module, far from the test that leaked it."""
    threads_before = set(threading.enumerate())
    children_before = _children()
    yield

    def left_running() -> tuple[list[threading.Thread], set[int]]:
        threads = [t for t in threading.enumerate() if t not in threads_before and _busy(t)]
        return threads, _children() - children_before

    wait_until(lambda: not any(left_running()), LEFTOVER_GRACE_S, 0.1)
    threads, children = left_running()
    names = sorted(t.name for t in threads)
    assert not threads and not children, f"left running: threads {names}, processes {children}"


# Idle workers that stay for the interpreter's life by design, holding nothing: event
# loops' default executors (Playwright's), AnyIO's thread pool and the blocking portal
# that schemathesis keeps for calling ASGI apps.
IDLE_THREAD_PREFIXES = ("asyncio_", "AnyIO worker thread", "asyncio-portal-")


def _busy(thread: threading.Thread) -> bool:
    return thread.is_alive() and not thread.name.startswith(IDLE_THREAD_PREFIXES)


def _children() -> set[int]:
    """Live (not zombie) child processes of this one, but for multiprocessing's resource
    tracker (one per interpreter, started with the first spawned process, idle)."""
    own = os.getpid()
    found = set()
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) != own or fields[0] == "Z":
                continue
            if b"resource_tracker" not in (proc / "cmdline").read_bytes():
                found.add(int(proc.name))
        except OSError:
            continue
    return found
