"""The emulator's two cameras: what the camera process renders, and how the control
process feeds it.

`make_renderers` is the render factory the camera process imports (see
`emulator.video.process`): it rebuilds the scene, the arm and one renderer per camera
from plain config dicts, and draws the world as the newest `SceneState` has it. It runs
in the camera process, so that is where the GL context is made (never in the emulator's
own process); it logs which renderer runs and why (`emulator.render.backends`).
`ScenePublisher` is a thread of the control process that samples the true state at the
video rate and hands it over without ever blocking the control loop for long.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from protocol.cameras import Cameras
from protocol.urdf import load_robot

from .render.backends import choose, make_renderer
from .render.underwater import UnderwaterLook
from .world.config import SceneConfig
from .world.meshes import BOARD_NAME, FixedSolids, SceneState, primitives_for

log = logging.getLogger(__name__)
CAMERA_NAMES = ("left", "right")


def renderer_config(
    scene: SceneConfig,
    cameras: Cameras,
    look: UnderwaterLook,
    renderer: str | None = None,
    options: Mapping[str, Any] | None = None,
) -> dict:
    """The picklable config the camera process rebuilds everything from.

    ``renderer``: "auto", "gl" or "numpy" (default: ``UW3HIL_RENDERER``, else auto);
    ``options``: keyword arguments of the renderer's class (benchmarks compare variants).
    """
    return {
        "scene": scene.model_dump(),
        "cameras": cameras.model_dump(),
        "look": look.model_dump(),
        "renderer": renderer,
        "options": dict(options or {}),
    }


def make_renderers(
    config: dict[str, Any],
) -> tuple[Sequence[str], Callable[[Mapping[str, Any], str], np.ndarray]]:
    scene = SceneConfig.model_validate(config["scene"])
    cameras = Cameras.model_validate(config["cameras"])
    look = UnderwaterLook.model_validate(config["look"])
    robot = load_robot()
    # One OpenCV thread: on these 640x480 operations its pool costs more CPU (waking and
    # joining workers on every call) than it saves, and the process's CPU is the budget.
    cv2.setNumThreads(1)
    choice = choose(config.get("renderer"))
    options = config.get("options") or {}
    if not log.isEnabledFor(logging.INFO):
        log.setLevel(logging.INFO)  # the camera process logs warnings only; this line counts
    say = log.info if choice.backend == "gl-egl" else log.warning
    say("camera renderer: %s (%s)", choice.backend, choice.reason)
    options = {"textures": {BOARD_NAME: scene.board.image()}, **options}
    renderers = {
        name: make_renderer(choice.backend, getattr(cameras, name), look, i, **options)
        for i, name in enumerate(CAMERA_NAMES)
    }
    cache: dict[str, Any] = {"key": None, "primitives": None}
    fixed = FixedSolids.of(scene)  # the seabed, the ROV, the bucket and the cable

    def render(state: Mapping[str, Any], camera: str) -> np.ndarray:
        scene_state = SceneState.from_dict(dict(state))
        # Both cameras draw the same world, and a still arm the same solids frame after
        # frame (only the snow and the noise move): build them once per pose.
        if cache["key"] != (pose := scene_state.pose()):
            cache["key"] = pose
            cache["primitives"] = primitives_for(scene, robot, scene_state, fixed)
        return renderers[camera].render(cache["primitives"], scene_state.time_s)

    return CAMERA_NAMES, render


class ScenePublisher:
    """Samples the node's true state at ``rate_hz`` and publishes it to the cameras."""

    def __init__(self, node: Any, publish: Callable[[dict], None], rate_hz: float) -> None:
        self.node = node
        self.publish = publish
        self.period = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="scene-publisher")

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            try:
                self.publish(self.node.scene_state().to_dict())
            except Exception:  # a broken camera process must not take the emulator down
                log.exception("cannot publish the scene state to the cameras")
