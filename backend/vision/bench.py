"""Timing of `estimate_pose`, of its uncertainty and of its refinement on the default
cameras (a benchmark, never a test assertion)."""

from __future__ import annotations

import statistics
import time

import numpy as np
from scipy.spatial.transform import Rotation

from protocol.cameras import DEFAULT_CAMERAS

from .camera import Camera
from .checked import checked_refined
from .refine import refine_pose
from .touch import ImageTaps, Taps, estimate_pose
from .uncertainty import pose_uncertainty

# A valid, fixed target in the work area the default cameras look at.
BENCH_POSITION_M = (1.25, 0.08, -0.55)
BENCH_ROTATION_XYZ_DEG = (10.0, 20.0, 30.0)
BENCH_AXIS_LENGTH_M = 0.1


def bench_taps(left: Camera, right: Camera) -> Taps:
    """Noise-free taps of the bench target: T, T + 0.1 m n_X, T + 0.1 m n_Y in each image."""
    rotation = Rotation.from_euler("xyz", BENCH_ROTATION_XYZ_DEG, degrees=True).as_matrix()
    origin = np.array(BENCH_POSITION_M)
    points = np.array(
        [
            origin,
            origin + BENCH_AXIS_LENGTH_M * rotation[:, 0],
            origin + BENCH_AXIS_LENGTH_M * rotation[:, 1],
        ]
    )

    def image(camera: Camera) -> ImageTaps:
        return ImageTaps(*(tuple(p) for p in camera.project(points).tolist()))

    return Taps(image(left), image(right))


def bench_estimate(n: int = 2000) -> float:
    """The median time of one `estimate_pose` call over ``n`` calls, microseconds."""
    return _median_us(lambda left, right, taps: estimate_pose(left, right, taps), n)


def bench_uncertainty(n: int = 500) -> float:
    """The median time of one `pose_uncertainty` call (what `checked_estimate` adds to the
    estimate) over ``n`` calls, microseconds."""
    return _median_us(lambda left, right, taps: pose_uncertainty(left, right, taps), n)


def bench_refined(n: int = 300) -> float:
    """The median time of one `refine_pose` call (the plain estimate, its least-squares
    refinement and the refined covariance) over ``n`` calls, milliseconds."""
    return _median_us(lambda left, right, taps: refine_pose(left, right, taps), n) / 1e3


def bench_checked(n: int = 50) -> float:
    """The median time of one `checked_refined` call, the backend's whole estimate (the
    plain estimate and its uncertainty, the fits from every start it needs, the checks)
    over ``n`` calls, milliseconds. The bench target is one the plain estimate is unsure
    of, so the further starts run."""
    return _median_us(lambda left, right, taps: checked_refined(left, right, taps), n) / 1e3


def _median_us(call, n: int) -> float:
    left = Camera.from_calibration(DEFAULT_CAMERAS.left)
    right = Camera.from_calibration(DEFAULT_CAMERAS.right)
    taps = bench_taps(left, right)
    for _ in range(min(n, 100)):  # warm-up
        call(left, right, taps)
    times_ns = []
    clock = time.perf_counter_ns
    for _ in range(n):
        start = clock()
        call(left, right, taps)
        times_ns.append(clock() - start)
    return statistics.median(times_ns) / 1e3
