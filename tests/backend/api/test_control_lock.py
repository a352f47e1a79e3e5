"""The control lock on a fake clock: every transition, and that on_change fires exactly
when the holder changes (the application stops the arm there)."""

from __future__ import annotations

import threading

import pytest

from backend.api.control_lock import ControlLock, HandoverRequest
from backend.api.security import Principal, Role
from backend.errors import NotInControl
from tests.fakes import FakeClock

ANN = Principal("ann", Role.OPERATOR)
BOB = Principal("bob", Role.OPERATOR)
CAT = Principal("cat", Role.SYSTEM)

Change = tuple[Principal | None, Principal | None, str]


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock(1000.0)


@pytest.fixture
def changes() -> list[Change]:
    return []


@pytest.fixture
def lock(clock: FakeClock, changes: list[Change]) -> ControlLock:
    return ControlLock(
        handover_timeout_s=10.0,
        clock=clock,
        on_change=lambda old, new, why: changes.append((old, new, why)),
    )


def held_by_ann(lock: ControlLock, changes: list[Change]) -> None:
    lock.acquire(ANN)
    changes.clear()


def test_a_new_lock_is_free(lock: ControlLock) -> None:
    assert lock.holder is None
    assert lock.snapshot() == {
        "holder": None,
        "holder_role": None,
        "since_s": None,
        "handover_request": None,
    }


@pytest.mark.parametrize("timeout", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_timeout_is_refused(timeout: float) -> None:
    with pytest.raises(ValueError, match="handover_timeout_s"):
        ControlLock(handover_timeout_s=timeout)


def test_acquire_a_free_lock(lock: ControlLock, changes: list[Change], clock: FakeClock) -> None:
    lock.acquire(ANN)
    assert lock.holder == ANN
    assert changes == [(None, ANN, "acquired")]
    clock.now += 2.345
    snap = lock.snapshot()
    assert (snap["holder"], snap["holder_role"], snap["since_s"]) == ("ann", "operator", 2.3)


def test_acquire_again_is_a_no_op(lock: ControlLock, changes: list[Change]) -> None:
    held_by_ann(lock, changes)
    lock.acquire(ANN)
    assert lock.holder == ANN
    assert changes == []


def test_acquire_held_by_another_is_refused_naming_the_holder(
    lock: ControlLock, changes: list[Change], clock: FakeClock
) -> None:
    held_by_ann(lock, changes)
    clock.now += 12.34
    with pytest.raises(NotInControl) as caught:
        lock.acquire(BOB)
    message = str(caught.value)
    assert "'ann' (operator)" in message and "12.3 s" in message
    assert "POST /api/v1/control/request" in message
    assert lock.holder == ANN
    assert changes == []


def test_release_frees_the_lock(lock: ControlLock, changes: list[Change]) -> None:
    held_by_ann(lock, changes)
    lock.release(ANN)
    assert lock.holder is None
    assert changes == [(ANN, None, "released")]
    lock.acquire(BOB)
    assert lock.holder == BOB


def test_release_by_a_non_holder_is_refused(lock: ControlLock, changes: list[Change]) -> None:
    with pytest.raises(NotInControl, match="nobody holds control"):
        lock.release(ANN)
    held_by_ann(lock, changes)
    with pytest.raises(NotInControl, match="held by 'ann'"):
        lock.release(BOB)
    assert lock.holder == ANN
    assert changes == []


def test_release_without_to_drops_a_pending_request(
    lock: ControlLock, changes: list[Change]
) -> None:
    held_by_ann(lock, changes)
    assert lock.request(BOB) == "pending"
    lock.release(ANN)
    assert lock.holder is None
    assert lock.snapshot()["handover_request"] is None
    assert changes == [(ANN, None, "released")]


def test_request_a_free_lock_is_granted(lock: ControlLock, changes: list[Change]) -> None:
    assert lock.request(BOB) == "granted"
    assert lock.holder == BOB
    assert changes == [(None, BOB, "acquired")]


def test_request_your_own_lock_is_granted_and_changes_nothing(
    lock: ControlLock, changes: list[Change]
) -> None:
    held_by_ann(lock, changes)
    assert lock.request(ANN) == "granted"
    assert lock.snapshot()["handover_request"] is None
    assert changes == []


def test_request_a_held_lock_is_pending(
    lock: ControlLock, changes: list[Change], clock: FakeClock
) -> None:
    held_by_ann(lock, changes)
    clock.now += 1.0
    assert lock.request(BOB) == "pending"
    clock.now += 3.26
    assert lock.holder == ANN
    assert lock.snapshot()["handover_request"] == {
        "from": "bob",
        "role": "operator",
        "waiting_s": 3.3,
        "granted_in_s": 6.7,
    }
    assert changes == []


def test_handing_over_to_the_requester(lock: ControlLock, changes: list[Change]) -> None:
    held_by_ann(lock, changes)
    lock.request(BOB)
    lock.release(ANN, to="bob")
    assert lock.holder == BOB
    assert lock.snapshot()["handover_request"] is None
    assert lock.snapshot()["since_s"] == 0.0
    assert changes == [(ANN, BOB, "handed over")]


def test_handing_over_to_someone_who_did_not_ask_changes_nothing(
    lock: ControlLock, changes: list[Change]
) -> None:
    held_by_ann(lock, changes)
    with pytest.raises(ValueError, match="nobody asked"):
        lock.release(ANN, to="bob")
    lock.request(BOB)
    before = lock.snapshot()
    with pytest.raises(ValueError, match="'bob' \\(operator\\) asked"):
        lock.release(ANN, to="cat")
    assert lock.holder == ANN
    assert lock.snapshot() == before
    assert changes == []


def test_a_non_holder_cannot_hand_over(lock: ControlLock, changes: list[Change]) -> None:
    held_by_ann(lock, changes)
    lock.request(BOB)
    with pytest.raises(NotInControl):
        lock.release(BOB, to="bob")
    assert lock.holder == ANN
    assert lock.snapshot()["handover_request"]["from"] == "bob"


def test_a_later_request_of_another_replaces_the_earlier(
    lock: ControlLock, changes: list[Change], clock: FakeClock
) -> None:
    held_by_ann(lock, changes)
    lock.request(BOB)
    clock.now += 5.0
    assert lock.request(CAT) == "pending"
    request = lock.snapshot()["handover_request"]
    assert (request["from"], request["role"], request["waiting_s"]) == ("cat", "system", 0.0)
    with pytest.raises(ValueError, match="'cat'"):
        lock.release(ANN, to="bob")


def test_asking_again_does_not_restart_the_timeout(
    lock: ControlLock, changes: list[Change], clock: FakeClock
) -> None:
    held_by_ann(lock, changes)
    lock.request(BOB)
    clock.now += 6.0
    lock.request(BOB)
    clock.now += 4.0
    lock.tick()
    assert lock.holder == BOB


def test_deny_clears_the_request(lock: ControlLock, changes: list[Change]) -> None:
    held_by_ann(lock, changes)
    lock.request(BOB)
    lock.deny(ANN)
    assert lock.snapshot()["handover_request"] is None
    assert lock.holder == ANN
    with pytest.raises(ValueError, match="no hand-over request"):
        lock.deny(ANN)
    assert changes == []


def test_deny_by_a_non_holder_is_refused(lock: ControlLock, changes: list[Change]) -> None:
    held_by_ann(lock, changes)
    lock.request(BOB)
    with pytest.raises(NotInControl):
        lock.deny(BOB)
    assert lock.snapshot()["handover_request"]["from"] == "bob"


def test_require(lock: ControlLock, changes: list[Change]) -> None:
    with pytest.raises(NotInControl, match="nobody holds control") as caught:
        lock.require(ANN)
    assert "POST /api/v1/control/acquire" in str(caught.value)
    held_by_ann(lock, changes)
    lock.require(ANN)
    with pytest.raises(NotInControl, match="held by 'ann' \\(operator\\)") as caught:
        lock.require(BOB)
    assert "POST /api/v1/control/request" in str(caught.value)


def test_identity_is_by_name() -> None:
    lock = ControlLock()
    lock.acquire(Principal("ann", Role.OPERATOR))
    lock.require(Principal("ann", Role.OPERATOR))  # an equal principal, another object
    assert lock.request(Principal("ann", Role.OPERATOR)) == "granted"
    with pytest.raises(NotInControl):
        lock.require(Principal("Ann", Role.OPERATOR))


def test_tick_grants_an_unanswered_request_after_the_timeout(
    lock: ControlLock, changes: list[Change], clock: FakeClock
) -> None:
    held_by_ann(lock, changes)
    asked = clock.now
    lock.request(BOB)
    clock.now = asked + 9.99
    lock.tick()
    assert lock.holder == ANN
    assert lock.snapshot()["handover_request"]["granted_in_s"] == 0.0
    assert changes == []
    clock.now = asked + 10.0
    lock.tick()
    assert lock.holder == BOB
    assert lock.snapshot()["handover_request"] is None
    assert changes == [(ANN, BOB, "hand-over request not answered in 10 s")]
    lock.tick()
    assert len(changes) == 1


def test_the_timeout_reason_names_the_configured_timeout(clock: FakeClock) -> None:
    seen: list[Change] = []
    lock = ControlLock(2.5, clock, lambda *change: seen.append(change))
    lock.acquire(ANN)
    lock.request(BOB)
    clock.now += 2.5
    lock.tick()
    assert seen[-1] == (ANN, BOB, "hand-over request not answered in 2.5 s")


def test_tick_without_a_request_does_nothing(
    lock: ControlLock, changes: list[Change], clock: FakeClock
) -> None:
    lock.tick()
    held_by_ann(lock, changes)
    clock.now += 1000.0
    lock.tick()
    assert lock.holder == ANN
    assert changes == []


def test_a_denied_request_is_never_granted_by_timeout(
    lock: ControlLock, changes: list[Change], clock: FakeClock
) -> None:
    held_by_ann(lock, changes)
    lock.request(BOB)
    lock.deny(ANN)
    clock.now += 60.0
    lock.tick()
    assert lock.holder == ANN
    assert changes == []


def test_the_callback_runs_outside_the_lock(clock: FakeClock) -> None:
    seen: list[dict] = []
    lock: ControlLock

    def on_change(old: Principal | None, new: Principal | None, why: str) -> None:
        seen.append(lock.snapshot())  # would deadlock if called under the internal lock

    lock = ControlLock(10.0, clock, on_change)
    # In a thread, so that a deadlock fails the test instead of hanging it.
    worker = threading.Thread(target=lock.acquire, args=(ANN,), daemon=True)
    worker.start()
    worker.join(timeout=5.0)
    assert not worker.is_alive()
    assert seen[0]["holder"] == "ann"


def test_handover_request_is_a_frozen_record() -> None:
    request = HandoverRequest(BOB, 3.0)
    with pytest.raises(AttributeError):
        request.at = 4.0  # type: ignore[misc]


def test_many_threads_acquiring_leave_exactly_one_holder() -> None:
    changes: list[Change] = []
    lock = ControlLock(on_change=lambda *change: changes.append(change))
    people = [Principal(f"p{i}", Role.OPERATOR) for i in range(32)]
    winners: list[Principal] = []
    start = threading.Barrier(len(people))

    def contend(who: Principal) -> None:
        start.wait()
        try:
            lock.acquire(who)
        except NotInControl:
            return
        winners.append(who)

    threads = [threading.Thread(target=contend, args=(p,)) for p in people]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(winners) == 1
    assert lock.holder == winners[0]
    assert changes == [(None, winners[0], "acquired")]


def test_many_threads_passing_control_keep_the_changes_consistent() -> None:
    changes: list[Change] = []
    guard = threading.Lock()

    def on_change(old: Principal | None, new: Principal | None, why: str) -> None:
        with guard:
            changes.append((old, new, why))

    lock = ControlLock(on_change=on_change)
    people = [Principal(f"p{i}", Role.OPERATOR) for i in range(8)]

    def churn(who: Principal) -> None:
        for _ in range(200):
            try:
                lock.acquire(who)
                lock.require(who)
                lock.release(who)
            except NotInControl:
                pass

    threads = [threading.Thread(target=churn, args=(p,)) for p in people]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert lock.holder is None
    acquired = [c for c in changes if c[2] == "acquired"]
    released = [c for c in changes if c[2] == "released"]
    assert len(acquired) == len(released) > 0
    assert all(old is None for old, _, _ in acquired)
    assert all(new is None for _, new, _ in released)
