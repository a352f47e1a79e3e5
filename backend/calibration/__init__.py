"""Camera calibration from a ChArUco board: detection, intrinsics, the stereo pair and
the pair's pose in the arm's base frame by hand-eye (docs/calibration.md)."""

from .errors import CalibrationError

__all__ = ["CalibrationError"]
