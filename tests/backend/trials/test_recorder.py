"""TrialRecorder: the step boundaries come from the switch events, nothing else."""

from __future__ import annotations

import threading

import pytest

from backend.api.models import TeleopIn
from backend.trials import NoTrial, TrialError, TrialRunning

ZERO = [0.0] * 6


def teleop(jaw: str = "stop", tool: str = "stop") -> dict:
    """The params Station.execute passes for a teleop command (REST and WebSocket alike)."""
    return TeleopIn(velocities_rad_s=ZERO, jaw=jaw, tool=tool).model_dump()


def command(recorder, clock, after_s: float, jaw: str = "stop", tool: str = "stop", **kw):
    return recorder.on_command(
        kw.get("command", "teleop"),
        teleop(jaw, tool),
        kw.get("result", "ok"),
        clock.advance(after_s),
    )


def test_the_three_switch_events_end_the_three_steps(recorder, clock, store):
    started = recorder.start("ann", 1, "conventional")
    assert started.status == "running" and started.started_at == clock.now
    assert command(recorder, clock, 5.0) is None  # jogging: no boundary
    approaching = command(recorder, clock, 25.0, jaw="open")
    assert approaching.approaching_s == pytest.approx(30.0)
    seizing = command(recorder, clock, 12.0, jaw="close")
    assert seizing.seizing_s == pytest.approx(12.0)
    done = command(recorder, clock, 70.0, tool="close")
    assert done.status == "complete" and done.displacing_s == pytest.approx(70.0)
    assert done.ended_at == clock.now
    assert done.total_s == pytest.approx(112.0)
    assert recorder.current is None
    assert store.get(started.id) == done
    assert done.step_end_at("seizing") == pytest.approx(started.started_at + 42.0)


def test_refused_and_other_commands_never_count(recorder, clock):
    recorder.start("ann", 1, "assisted")
    for result in ("refused", "error"):
        assert command(recorder, clock, 1.0, jaw="open", result=result) is None
    assert command(recorder, clock, 1.0, jaw="open", command="go") is None
    assert recorder.on_command("teleop", None, "ok", clock.advance(1.0)) is None
    assert recorder.current.approaching_s is None
    assert command(recorder, clock, 1.0, jaw="open").approaching_s == pytest.approx(5.0)


def test_only_the_current_steps_event_counts(recorder, clock):
    recorder.start("ann", 1, "conventional")
    # jaw close and tool close before the jaw has opened are ordinary tele-operation
    assert command(recorder, clock, 2.0, jaw="close") is None
    assert command(recorder, clock, 2.0, tool="close") is None
    assert command(recorder, clock, 2.0, jaw="open").approaching_s == pytest.approx(6.0)
    # repeated opens (a held jaw button sends one every 100 ms) and an early tool close
    for _ in range(5):
        assert command(recorder, clock, 0.1, jaw="open") is None
    assert command(recorder, clock, 1.0, tool="close") is None
    assert command(recorder, clock, 1.5, jaw="close").seizing_s == pytest.approx(3.0)
    assert command(recorder, clock, 1.0, jaw="close") is None  # a second close
    assert command(recorder, clock, 1.0, jaw="open") is None  # reopening: still displacing
    assert command(recorder, clock, 4.0, tool="close").displacing_s == pytest.approx(6.0)


def test_one_command_ends_one_step_only(recorder, clock):
    recorder.start("ann", 1, "conventional")
    first = command(recorder, clock, 3.0, jaw="open", tool="close")
    assert first.approaching_s == pytest.approx(3.0) and first.seizing_s is None


def test_a_command_from_before_the_start_is_ignored(recorder, clock):
    trial = recorder.start("ann", 1, "conventional")
    stale = recorder.on_command("teleop", teleop("open"), "ok", trial.started_at - 0.5)
    assert stale is None and recorder.current.approaching_s is None


def test_no_trial_no_recording(recorder, clock):
    assert command(recorder, clock, 1.0, jaw="open") is None
    assert recorder.store.list() == []


def test_abort_keeps_the_finished_steps(recorder, clock, store):
    recorder.start("ann", 2, "assisted", notes="first try")
    command(recorder, clock, 10.0, jaw="open")
    clock.advance(3.0)
    aborted = recorder.abort("the jaw slipped")
    assert aborted.status == "aborted" and aborted.approaching_s == pytest.approx(10.0)
    assert aborted.seizing_s is None and aborted.ended_at == clock.now
    assert aborted.notes == "first try; the jaw slipped"
    assert recorder.current is None and store.get(aborted.id) == aborted
    assert command(recorder, clock, 1.0, jaw="close") is None
    with pytest.raises(NoTrial, match="no trial is running"):
        recorder.abort()


def test_a_second_start_while_running_is_refused(recorder, clock):
    first = recorder.start("ann", 1, "conventional")
    with pytest.raises(TrialRunning, match=rf"trial {first.id} \(ann, set 1, conventional\)"):
        recorder.start("bob", 1, "assisted")
    assert len(recorder.store) == 1
    recorder.abort()
    assert recorder.start("bob", 1, "assisted").id == first.id + 1


def test_a_bad_start_is_refused_by_field_and_stores_nothing(recorder):
    with pytest.raises(TrialError, match="'set_index'"):
        recorder.start("ann", 0, "conventional")
    with pytest.raises(TrialError, match="'mode'"):
        recorder.start("ann", 1, "teleop")
    with pytest.raises(TrialError, match="'source'"):
        recorder.start("ann", 1, "assisted", source="import-ish")
    assert recorder.current is None and len(recorder.store) == 0


def test_concurrent_commands_end_each_step_once(recorder, clock):
    # The station calls on_command from the event loop and from REST worker threads.
    recorder.start("ann", 1, "conventional")
    clock.advance(1.0)
    results = []
    barrier = threading.Barrier(8)

    def send() -> None:
        barrier.wait()
        results.append(recorder.on_command("teleop", teleop("open"), "ok", clock.now))

    threads = [threading.Thread(target=send) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sum(r is not None for r in results) == 1
    assert recorder.current.approaching_s == pytest.approx(1.0)
