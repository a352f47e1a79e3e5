"""The control lock: one principal at a time may command motion (docs/api.md).

Two operator stations commanding one arm would fight each other, so motion needs the lock
and everyone else is a viewer until a hand-over. A hand-over is asked for, and granted by
the holder, or by the lock itself when the holder neither answers nor commands for the
whole timeout (the holder may have walked away from the screen). A holder who is jogging
is never passed over by the clock: taking control from an active holder is an explicit
`take_over`, audited like every command. Every change of holder is reported through
`on_change`, where the application stops the arm: nobody inherits a motion they did not
start.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..errors import NotInControl
from .security import Principal

OnChange = Callable[[Principal | None, Principal | None, str], None]

ACQUIRE_HINT = "POST /api/v1/control/acquire"
REQUEST_HINT = "POST /api/v1/control/request"


@dataclass(frozen=True)
class HandoverRequest:
    requester: Principal
    at: float  # the lock's clock() when asked


class ControlLock:
    """Who holds control, and who has asked for it. Safe to use from several threads."""

    def __init__(
        self,
        handover_timeout_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        on_change: OnChange | None = None,
    ) -> None:
        if not (math.isfinite(handover_timeout_s) and handover_timeout_s > 0.0):
            raise ValueError(f"handover_timeout_s must be > 0, got {handover_timeout_s!r}")
        self._timeout = float(handover_timeout_s)
        self._clock = clock
        self._on_change = on_change
        self._lock = threading.Lock()
        self._holder: Principal | None = None
        self._since = 0.0
        self._request: HandoverRequest | None = None
        self._heard = -math.inf  # the holder's last accepted command, clock()

    @property
    def holder(self) -> Principal | None:
        with self._lock:
            return self._holder

    def acquire(self, who: Principal) -> None:
        with self._lock:
            if self._holds(who):
                return
            if self._holder is not None:
                raise NotInControl(f"{self._held_by()}; ask for a hand-over with {REQUEST_HINT}")
            change = self._set_holder(who, "acquired")
        self._notify(change)

    def release(self, who: Principal, to: str | None = None) -> None:
        """Give control up; with `to`, hand it to the principal who asked for it.

        Without `to` the lock is free and a pending request is dropped rather than granted:
        the requester then takes control explicitly, knowing the arm is theirs.
        """
        with self._lock:
            self._check_holder(who, "release control")
            if to is None:
                change = self._set_holder(None, "released")
            else:
                if self._request is None:
                    raise ValueError(f"cannot hand control to {to!r}: nobody asked for it")
                asked = self._request.requester
                if asked.name != to:
                    raise ValueError(
                        f"cannot hand control to {to!r}: {asked.name!r} ({asked.role.value}) "
                        "asked for it"
                    )
                change = self._set_holder(asked, "handed over")
        self._notify(change)

    def request(self, who: Principal) -> str:
        """'granted' if `who` holds control now, else 'pending' (the holder is asked)."""
        with self._lock:
            if self._holds(who):
                return "granted"
            if self._holder is None:
                change = self._set_holder(who, "acquired")
            else:
                # Asking again keeps the original time, so repeating a request cannot push
                # its timeout further out; a request of someone else replaces it.
                if self._request is None or self._request.requester.name != who.name:
                    self._request = HandoverRequest(who, self._clock())
                return "pending"
        self._notify(change)
        return "granted"

    def deny(self, who: Principal) -> None:
        with self._lock:
            self._check_holder(who, "deny a hand-over")
            if self._request is None:
                raise ValueError("there is no hand-over request to deny")
            self._request = None

    def require(self, who: Principal, action: str = "command the arm") -> None:
        """Raise NotInControl unless `who` holds control."""
        with self._lock:
            self._check_holder(who, action)

    def commanded(self, who: Principal) -> None:
        """The holder was heard from (an accepted command): an unanswered request's clock
        only runs out while the holder is silent."""
        with self._lock:
            if self._holds(who):
                self._heard = self._clock()

    def take_over(self, who: Principal) -> None:
        """Take control from whoever holds it, now: for when the holder cannot be reached
        and the arm needs someone. The holder's motion is stopped (`on_change`)."""
        with self._lock:
            if self._holds(who):
                return
            previous = self._holder
            reason = f"taken over from {previous.name}" if previous else "acquired"
            change = self._set_holder(who, reason)
        self._notify(change)

    def tick(self) -> None:
        """Grant a hand-over request that the holder has neither answered nor commanded
        through for the whole timeout."""
        with self._lock:
            request = self._request
            now = self._clock()
            if request is None or now - max(request.at, self._heard) < self._timeout:
                return
            change = self._set_holder(
                request.requester, f"hand-over request not answered in {self._timeout:g} s"
            )
        self._notify(change)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            now = self._clock()
            holder = self._holder
            pending = None
            if self._request is not None:
                waiting = now - self._request.at
                silent = now - max(self._request.at, self._heard)
                pending = {
                    "from": self._request.requester.name,
                    "role": self._request.requester.role.value,
                    "waiting_s": round(waiting, 1),
                    # from now, if the holder stays silent; any command starts it again
                    "granted_in_s": round(max(0.0, self._timeout - silent), 1),
                }
            return {
                "holder": holder.name if holder else None,
                "holder_role": holder.role.value if holder else None,
                "since_s": round(now - self._since, 1) if holder else None,
                "handover_request": pending,
            }

    # Helpers below are called with self._lock held.

    def _holds(self, who: Principal) -> bool:
        return self._holder is not None and self._holder.name == who.name

    def _held_by(self) -> str:
        holder = self._holder
        assert holder is not None
        held = self._clock() - self._since
        return f"control is held by {holder.name!r} ({holder.role.value}) for {held:.1f} s"

    def _check_holder(self, who: Principal, action: str) -> None:
        if self._holds(who):
            return
        if self._holder is None:
            raise NotInControl(
                f"nobody holds control, so {who.name!r} cannot {action}; "
                f"take control with {ACQUIRE_HINT}"
            )
        raise NotInControl(
            f"{self._held_by()}, so {who.name!r} cannot {action}; "
            f"ask for a hand-over with {REQUEST_HINT}"
        )

    def _set_holder(
        self, new: Principal | None, reason: str
    ) -> tuple[Principal | None, Principal | None, str]:
        old = self._holder
        self._holder = new
        self._since = self._clock()
        self._request = None
        return old, new, reason

    def _notify(self, change: tuple[Principal | None, Principal | None, str]) -> None:
        # Outside self._lock, so the callback may read the lock (or stop the arm) freely.
        if self._on_change is not None:
            self._on_change(*change)
