"""`uw3hil calibrate`: the cameras' calibration from a ChArUco board (docs/calibration.md)."""
