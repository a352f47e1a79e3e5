"""Real-time scheduling helpers of protocol.timing, each run in a thread of its own so
the test process keeps its policy whatever happens."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from protocol.timing import TimedLatenessStats, go_realtime, realtime
from rig.bench.gc_pause import run_probe
from tests.fakes import FakeClock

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


# -- the scheduled runner, on a fake clock --------------------------------------------------
def scheduled(lateness: list[float], period: float = 0.01, tolerance: float = 0.002):
    """A ScheduledRunner whose cycle asks for ``period`` and whose waits overshoot each
    deadline by the next of ``lateness``; returns (runner, wake-up times)."""
    from protocol.timing import ScheduledRunner

    clock = FakeClock()
    late = iter(lateness)
    wakes: list[float] = []

    def wait(timeout: float) -> bool:
        clock.now += timeout + next(late, 0.0)
        return True

    runner = ScheduledRunner(tolerance, clock=clock, wait=wait)

    def cycle(now: float) -> float:
        wakes.append(now)
        if len(wakes) > len(lateness):
            runner.stop()
        return now - (now - 100.0) % period + period  # the next grid point

    runner.run(cycle)
    return runner, wakes


def test_scheduled_runner_counts_only_wake_ups_late_beyond_its_tolerance():
    runner, wakes = scheduled([0.0005, 0.0, 0.003, 0.0019, 0.0021, 0.0])
    assert runner.stats.overruns == 2  # 3 ms and 2.1 ms against 2 ms
    assert runner.stats.cycles == runner.wakeups == len(wakes) == 7
    assert runner.stats.worst_s == pytest.approx(0.003)
    assert sorted(runner.stats.samples()) == pytest.approx(
        sorted([0.0, 0.0005, 0.0, 0.003, 0.0019, 0.0021, 0.0])
    )


def test_scheduled_runner_keeps_its_grid_after_a_late_wake_up():
    _, wakes = scheduled([0.0, 0.004, 0.0, 0.0])
    # Wake-ups land on 100.00, .01, .024 (late), .03, .04: lateness does not accumulate.
    assert wakes == pytest.approx([100.0, 100.01, 100.024, 100.03, 100.04])


def test_scheduled_runner_wakes_early_and_measures_from_the_cause():
    from protocol.timing import ScheduledRunner

    clock = FakeClock()
    wakes: list[float] = []
    runner: ScheduledRunner

    def wait(timeout: float) -> bool:
        if len(wakes) == 1:  # a frame arrives 3 ms into the wait; woken 0.5 ms after it
            clock.now += 0.003
            runner.wake(clock.now)
            clock.now += 0.0005
        else:
            clock.now += timeout
        return True

    runner = ScheduledRunner(0.002, clock=clock, wait=wait)

    def cycle(now: float) -> float:
        wakes.append(now)
        if len(wakes) == 3:
            runner.stop()
        return 100.0 + 0.01 * len(wakes)

    runner.run(cycle)
    assert wakes == pytest.approx([100.0, 100.0035, 100.02])
    assert max(runner.stats.samples()) == pytest.approx(0.0005)
    assert runner.stats.overruns == 0


def test_timed_lateness_window_forgets_old_samples():
    from protocol.timing import TimedLatenessStats

    stats = TimedLatenessStats(window_s=1.0)
    stats.add_at(0.0, 0.009, True)
    for k in range(1, 100):
        stats.add_at(0.3 + k * 0.005, 0.001, False)  # up to 0.795 s
    assert stats.percentile(100) == pytest.approx(0.009)  # still inside the window
    stats.add_at(1.6, 0.001, False)
    assert stats.percentile(100) == pytest.approx(0.001)  # the 9 ms one left the window
    assert stats.overruns == 1 and stats.cycles == 101


def test_lateness_stats_can_be_read_while_the_loop_adds_to_them() -> None:
    """The harness and the heartbeat read the stats from other threads than the loop's."""
    stats = TimedLatenessStats(window_s=1e9)
    done = threading.Event()
    errors: list[BaseException] = []

    def add() -> None:
        for k in range(200_000):
            stats.add_at(float(k), 1e-4, overrun=False)
        done.set()

    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # hand the GIL over as often as possible
    try:
        writer = threading.Thread(target=add)
        writer.start()
        while not done.is_set():
            try:
                stats.percentile(99)
            except RuntimeError as exc:  # "deque mutated during iteration"
                errors.append(exc)
                break
        writer.join()
    finally:
        sys.setswitchinterval(switch)
    assert not errors, errors
    assert stats.cycles == 200_000


def test_wait_until_gives_the_first_truthy_value() -> None:
    from protocol.timing import wait_until

    answers = iter([0, None, "", 7, 8])
    assert wait_until(lambda: next(answers), timeout=5.0, poll_s=0.0) == 7
    assert next(answers) == 8  # asked no more once it held


def test_wait_until_gives_the_last_falsy_value_after_asking_at_the_deadline() -> None:
    from protocol.timing import wait_until

    asked = []
    assert wait_until(lambda: asked.append(1) or [], timeout=0.05, poll_s=0.01) == []
    assert len(asked) >= 2


def test_freezing_start_up_objects_leaves_the_collector_little_to_sweep():
    """In a process of its own with a built backend (the bench's probe): the objects the
    collector's full sweep walks, before and after the freeze."""
    swept = run_probe()
    before, after = swept["swept_before"], swept["swept_after"]
    assert before > 10_000 and swept["frozen"] > 0.9 * before, swept  # many, all frozen
    assert after < before / 100, f"{after} of {before} objects still swept"
