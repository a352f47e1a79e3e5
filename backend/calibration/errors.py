"""The calibration's one exception: bad input, named with what is allowed."""

from __future__ import annotations


class CalibrationError(ValueError):
    """The views cannot calibrate: too few, the board never fully seen, a degenerate
    motion. The message says what was wrong and what is needed."""
