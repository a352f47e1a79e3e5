"""The WebSocket's per-client message budget, on a clock the test moves."""

from __future__ import annotations

from backend.api.budget import MessageBudget
from tests.fakes import FakeClock


def test_a_seconds_worth_at_once_then_one_per_period():
    clock = FakeClock()
    budget = MessageBudget(10.0, clock)
    assert all(budget.take() for _ in range(10))
    assert not budget.take()
    clock.now += 0.15  # one and a half messages' worth comes back: one whole
    assert budget.take() and not budget.take()


def test_idle_time_never_saves_up_more_than_a_second():
    clock = FakeClock()
    budget = MessageBudget(10.0, clock)
    clock.now += 3600.0
    assert sum(budget.take() for _ in range(50)) == 10


def test_exhausted_only_after_another_seconds_worth_over_it():
    clock = FakeClock()
    budget = MessageBudget(10.0, clock)
    for _ in range(10):
        budget.take()
    for _ in range(10):
        assert not budget.take() and not budget.exhausted
    assert not budget.take() and budget.exhausted


def test_room_again_forgives_the_run_over_it():
    clock = FakeClock()
    budget = MessageBudget(10.0, clock)
    for _ in range(15):
        budget.take()
    assert budget.over == 5
    clock.now += 0.15
    assert budget.take() and budget.over == 0
