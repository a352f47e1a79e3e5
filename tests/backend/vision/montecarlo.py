"""Monte Carlo over random stereo rigs for the estimate's statistical tests: each case is
a random scene (`scenes.random_scene`, in both images) tapped with Gaussian noise, drawn
from a seed of its own, and the cases are shared between the machine's cores, so that the
outcome does not depend on how they are split and 10,000 cases take half the time."""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from backend.vision import ImageTaps, Taps

from .scenes import Scene, in_both_images, random_scene

# (scene, noisy taps, sigma) -> one case's outcome (a tuple of numbers, or None: refused)
Judge = Callable[[Scene, Taps, float], tuple | None]


def noisy_case(seed: tuple[int, ...], sigma: float) -> tuple[Scene, Taps]:
    rng = np.random.default_rng(seed)
    while not in_both_images(scene := random_scene(rng)):
        pass
    exact = scene.taps()
    noisy = np.array([exact.left, exact.right]) + rng.normal(0.0, sigma, (2, 3, 2))
    return scene, Taps(*(ImageTaps(*(tuple(p) for p in image.tolist())) for image in noisy))


def _run(judge: Judge, seed: int, sigma: float, indices: range) -> list:
    return [judge(*noisy_case((seed, i), sigma), sigma) for i in indices]


def outcomes(judge: Judge, count: int, sigma: float, seed: int) -> list:
    """``judge`` on ``count`` cases at ``sigma`` px, in order; ``judge`` must be a module
    level function (it is sent to the worker processes)."""
    workers = max(1, min(os.cpu_count() or 1, 4))
    bounds = np.linspace(0, count, workers + 1).astype(int)
    chunks = [range(int(a), int(b)) for a, b in itertools.pairwise(bounds)]
    if workers == 1:
        return _run(judge, seed, sigma, chunks[0])
    with ProcessPoolExecutor(workers) as pool:
        parts = pool.map(_run, [judge] * workers, [seed] * workers, [sigma] * workers, chunks)
        return [outcome for part in parts for outcome in part]
