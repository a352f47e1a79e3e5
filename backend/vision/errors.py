"""The vision package's exceptions."""

from __future__ import annotations

from collections.abc import Iterable

TAP_KEYS = ("t", "x", "y")
SIDES = ("left", "right")


class DegenerateTaps(ValueError):
    """The taps do not define a pose; the message names the problem and what is allowed.

    ``redo``: the taps the operator should place again, ``(side, key)`` pairs such as
    ``("left", "x")``, the likeliest first (empty when no one tap is to blame).
    """

    def __init__(self, message: str, redo: Iterable[tuple[str, str]] = ()) -> None:
        super().__init__(message)
        self.redo = tuple(redo)
        for side, key in self.redo:
            if side not in SIDES or key not in TAP_KEYS:
                raise ValueError(f"redo names a tap as (side, key), got {(side, key)!r}")
