"""Real-time scheduling helpers of protocol.timing, each run in a thread of its own so
the test process keeps its policy whatever happens."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from protocol.timing import go_realtime, realtime

pytestmark = pytest.mark.skipif(
    not hasattr(os, "sched_getscheduler"), reason="no POSIX scheduling on this OS"
)
CHILD_POLICY = "import os; print(os.sched_getscheduler(0))"


def in_thread(body):
    out = {}

    def run() -> None:
        out["value"] = body()

    thread = threading.Thread(target=run)
    thread.start()
    thread.join(timeout=30)
    return out["value"]


def fifo_allowed() -> bool:
    def probe() -> bool:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except OSError:
            return False
        return True

    return in_thread(probe)


def test_priority_zero_leaves_the_thread_as_it_is():
    def body():
        before = os.sched_getscheduler(0)
        return go_realtime(0, "a test"), before, os.sched_getscheduler(0)

    raised, before, after = in_thread(body)
    assert not raised and after == before


def test_realtime_holds_only_inside_the_block():
    def body():
        before = os.sched_getscheduler(0)
        with realtime(5, "a test"):
            inside = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        return before, inside, os.sched_getscheduler(0)

    before, inside, after = in_thread(body)
    assert after == before
    expected = (os.SCHED_FIFO, 5) if fifo_allowed() else (before, 0)
    assert inside == expected


def test_reset_on_fork_starts_children_at_normal_priority():
    if not fifo_allowed():
        pytest.skip("this user may not use SCHED_FIFO (no root, CAP_SYS_NICE or rtprio)")

    def body():
        go_realtime(5, "a test", reset_on_fork=True)
        run = subprocess.run([sys.executable, "-c", CHILD_POLICY], capture_output=True, text=True)
        return os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK, int(run.stdout)

    mine, childs = in_thread(body)
    assert mine == os.SCHED_FIFO and childs == os.SCHED_OTHER
