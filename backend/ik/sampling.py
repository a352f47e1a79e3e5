"""Random joint configurations and the poses they reach, for tests and benchmarks."""

from __future__ import annotations

import math

import numpy as np

from backend.kinematics import ArmKinematics


def random_configuration(
    kin: ArmKinematics, rng: np.random.Generator, margin_rad: float = 0.0
) -> np.ndarray:
    """Joint angles (rad) uniform in [lower + margin, upper - margin]; a continuous joint
    uniform in [-pi, pi] (every orientation of it, no limit to keep off)."""
    lower = np.where(kin.continuous, -math.pi, kin.lower + margin_rad)
    upper = np.where(kin.continuous, math.pi, kin.upper - margin_rad)
    if np.any(lower > upper):
        raise ValueError(f"margin_rad {margin_rad} leaves no range for some joint")
    return rng.uniform(lower, upper)


def random_reachable_pose(
    kin: ArmKinematics, rng: np.random.Generator, margin_rad: float = 0.0
) -> np.ndarray:
    """A 4x4 TCP pose (base frame, m) reachable within the joint limits minus margin_rad:
    fk of `random_configuration`. Use random_configuration + kin.fk to keep the q."""
    return kin.fk(random_configuration(kin, rng, margin_rad))
