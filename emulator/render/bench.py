"""Timing of `Renderer.render` on a synthetic work-site scene (a benchmark, never a test).

The scene stands in for the emulator's world: a seabed, a cable lying across it, rocks,
posts, an arm-like chain of links and a tool, ~60 primitives and ~1500 polygons, in front
of the default cameras (their work area is ~1.7 m away, in front of and below the base).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from protocol.cameras import DEFAULT_CAMERAS, CameraCalibration

from .renderer import Renderer
from .underwater import UnderwaterLook

SEABED_Z_M = -0.9
SCENE_SEED = 7
CABLE_X_M = 1.5
ARM_BASE_M = (0.2, 0.0, 0.1)
ARM_REACH_M = (1.1, 0.0, -0.75)  # base to the work area


@dataclass(frozen=True)
class Part:
    """A scene primitive (satisfies `geometry.Primitive`)."""

    shape: str
    size: tuple[float, ...]
    pose: np.ndarray
    rgb: tuple[float, float, float]
    name: str = field(default="")


def pose(position_m: tuple[float, float, float], rotvec: tuple[float, float, float] = (0, 0, 0)):
    """A 4x4 base <- part transform from a position (m) and a rotation vector (rad)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = position_m
    return T


def _footprints(rng: np.random.Generator, radii: list[float]) -> list[tuple[float, float]]:
    """Seabed positions (x, y) for discs of ``radii`` that overlap neither each other nor the
    cable (painter's algorithm cannot sort interpenetrating solids)."""
    placed: list[tuple[float, float, float]] = []
    for radius in radii:
        while True:
            x, y = rng.uniform((0.6, -1.6), (3.2, 1.6))
            clear_of_cable = abs(x - CABLE_X_M) > radius + 0.06
            if clear_of_cable and all(np.hypot(x - a, y - b) > radius + r for a, b, r in placed):
                placed.append((x, y, radius))
                break
    return [(x, y) for x, y, _ in placed]


def synthetic_scene(time_s: float = 0.0) -> list[Part]:
    """~60 primitives; the arm-like chain swings slowly with ``time_s`` (s)."""
    rng = np.random.default_rng(SCENE_SEED)
    parts = [
        Part("plane", (4.0, 4.0), pose((1.6, 0.0, SEABED_Z_M)), (0.55, 0.5, 0.38), "seabed"),
        Part(
            "cylinder",
            (0.04, 4.0),
            pose((CABLE_X_M, 0.0, SEABED_Z_M + 0.04), (np.pi / 2, 0.0, 0.0)),
            (0.95, 0.75, 0.1),
            "cable",
        ),
    ]
    rocks = [tuple(rng.uniform(0.05, 0.25, 3)) for _ in range(36)]
    spots = _footprints(rng, [0.5 * np.hypot(r[0], r[1]) for r in rocks] + [0.05] * 8)
    for i, (size, (x, y)) in enumerate(zip(rocks, spots, strict=False)):
        grey = (rng.uniform(0.25, 0.5),) * 3
        at = pose((x, y, SEABED_Z_M + size[2] / 2.0), (0.0, 0.0, rng.uniform(0.0, 3.0)))
        parts.append(Part("box", size, at, grey, f"rock{i}"))
    for i, (x, y) in enumerate(spots[len(rocks) :]):
        at = pose((x, y, SEABED_Z_M + 0.3))
        parts.append(Part("cylinder", (0.05, 0.6), at, (0.7, 0.3, 0.2), f"post{i}"))
    swing = 0.3 * np.sin(0.5 * time_s)
    reach = Rotation.from_rotvec((0.0, 0.0, swing)).apply(ARM_REACH_M)
    axis = Rotation.align_vectors([reach], [[0.0, 0.0, 1.0]])[0].as_rotvec()  # local z -> reach
    for i in range(12):  # links along the reach, short enough not to touch
        position = np.array(ARM_BASE_M) + (i + 0.5) / 12.0 * reach
        shape, size = ("cylinder", (0.05, 0.09)) if i % 2 else ("box", (0.12, 0.1, 0.09))
        parts.append(Part(shape, size, pose(position, axis), (0.85, 0.85, 0.8), f"link{i}"))
    tool = np.array(ARM_BASE_M) + 1.08 * reach
    parts.append(Part("box", (0.12, 0.12, 0.1), pose(tool, axis), (1.0, 0.5, 0.0), "tool"))
    return parts


def bench_render(
    n: int = 50,
    calibration: CameraCalibration | None = None,
    look: UnderwaterLook | None = None,
    renderer_cls: type = Renderer,
) -> float:
    """The median time of one ``render`` of the synthetic scene over ``n`` calls, ms.

    Default: the left default camera (640x480), the full default look, the NumPy renderer
    (``renderer_cls``: any class with `Renderer`'s interface).
    """
    renderer = renderer_cls(calibration or DEFAULT_CAMERAS.left, look)
    scenes = [synthetic_scene(0.05 * i) for i in range(n)]
    for scene in scenes[: min(n, 5)]:  # warm-up: tessellation cache, allocator
        renderer.render(scene, 0.0)
    times_ns = []
    clock = time.perf_counter_ns
    for i, scene in enumerate(scenes):
        start = clock()
        renderer.render(scene, 0.05 * i)
        times_ns.append(clock() - start)
    return statistics.median(times_ns) / 1e6
