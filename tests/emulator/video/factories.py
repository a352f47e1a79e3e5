"""Tiny render factories for the camera-process tests (the real renderer lives elsewhere).

`counter_factory` follows the contract of `emulator.video.process`: two cameras whose
images encode the state's ``counter`` as the grey level of the whole frame, so a test can
read the value back from a decoded JPEG without any OCR.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np


def grey_level(counter: int) -> int:
    """The grey level that stands for ``counter``: steps of 40 survive JPEG easily."""
    return (40 * counter) % 240 + 10


Render = Callable[[Mapping[str, Any], str], np.ndarray]


def counter_factory(config: dict[str, Any]) -> tuple[list[str], Render]:
    width = int(config.get("width", 160))
    height = int(config.get("height", 120))
    names = list(config.get("cameras", ["left", "right"]))

    def render(state: Mapping[str, Any], camera: str) -> np.ndarray:
        image = np.full((height, width, 3), grey_level(int(state["counter"])), np.uint8)
        image[:, : width // 8, names.index(camera) % 3] = 255  # tells the cameras apart
        return image

    return names, render


def failing_factory(config: dict[str, Any]) -> tuple[list[str], Render]:
    raise RuntimeError("this factory always fails")


def broken_render_factory(config: dict[str, Any]) -> tuple[list[str], Render]:
    def render(state: Mapping[str, Any], camera: str) -> np.ndarray:
        raise ZeroDivisionError("broken renderer")

    return ["only"], render
