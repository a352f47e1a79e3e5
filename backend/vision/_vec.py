"""3-vector helpers on Python floats (faster than numpy for single small vectors)."""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = Sequence[float]


def add(a: Vec, b: Vec) -> list[float]:
    return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]


def sub(a: Vec, b: Vec) -> list[float]:
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def scale(a: Vec, k: float) -> list[float]:
    return [a[0] * k, a[1] * k, a[2] * k]


def dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec, b: Vec) -> list[float]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def norm(a: Vec) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def unit(a: Vec) -> list[float]:
    return scale(a, 1.0 / norm(a))
