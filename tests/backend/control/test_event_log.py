"""The supervisor's event log keeps its newest events only; a reader that follows it by
event number (`uw3hil backend --no-api` logs every event so) still sees every new one,
however many came before."""

from __future__ import annotations

import numpy as np

from backend.control.controllers import HoldController, TeleopController
from backend.control.supervisor import EVENTS_KEPT, Supervisor
from protocol.messages import N_JOINTS


def test_a_reader_following_by_number_sees_every_event_past_the_logs_bound() -> None:
    supervisor = Supervisor(HoldController(np.ones(N_JOINTS)), TeleopController(0.3))
    seen, read = 0, []
    for k in range(3 * EVENTS_KEPT):
        supervisor.now = float(k)
        supervisor.enable()  # one event each
        if k % 7 == 0:  # the reader polls now and then, several events at a time
            for event in supervisor.events_after(seen):
                read.append(event.time)
                seen = event.seq
    read += [event.time for event in supervisor.events_after(seen)]
    assert read == [float(k) for k in range(3 * EVENTS_KEPT)]
    assert len(supervisor.events) == EVENTS_KEPT


def test_events_pushed_out_of_the_log_are_gone_not_repeated() -> None:
    supervisor = Supervisor(HoldController(np.ones(N_JOINTS)), TeleopController(0.3))
    for k in range(EVENTS_KEPT + 50):
        supervisor.now = float(k)
        supervisor.enable()
    kept = supervisor.events_after(0)
    assert [e.time for e in kept] == [float(k) for k in range(50, EVENTS_KEPT + 50)]
    assert supervisor.events_after(kept[-1].seq) == []
