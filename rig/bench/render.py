"""The camera renderer's figures for `uw3hil bench`: one camera frame, rendered and JPEG
encoded, on the real default scene (the rig's config, the arm moving), with the renderer
the camera process would choose and with the NumPy fallback, in the same run.

It runs in a spawned child, as the camera process does: the GL context is made there.
"""

from __future__ import annotations

import math
import multiprocessing
import sys
import time

import numpy as np

FRAMES = 40  # per camera and renderer: 2 s of video at 20 fps
WARM_UP = 3
FPS = 20.0
JPEG_QUALITY = 80  # [emulator.video] jpeg_quality's default


def render_figures(frames: int = FRAMES) -> dict:
    """Median and p95 time of one frame (render + JPEG encode), ms, for both renderers."""
    print("bench: camera rendering, GL and the NumPy fallback", file=sys.stderr)
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(_measure_all, (frames,))


def _measure_all(frames: int) -> dict:
    from emulator.render.backends import NUMPY, choose

    chosen = choose().backend
    figures = {"render_backend": chosen}
    main = _measure(chosen, frames)
    runs = [("render", main), ("render_still", _measure(chosen, frames, still=True))]
    if chosen != NUMPY:  # the lens and the look as a GL pass (llvmpipe: costs more)
        runs.append(("render_gl_gpu_lens", _measure(chosen, frames, {"gpu_lens": True})))
    runs.append(("render_fallback", main if chosen == NUMPY else _measure(NUMPY, frames)))
    for prefix, times in runs:
        wall, cpu = times
        figures[f"{prefix}_ms_p50"] = round(float(np.percentile(wall, 50)), 2)
        figures[f"{prefix}_ms_p95"] = round(float(np.percentile(wall, 95)), 2)
        figures[f"{prefix}_cpu_ms_p50"] = round(float(np.percentile(cpu, 50)), 2)
    return figures


def _states(frames: int, still: bool = False) -> list[dict]:
    """The arm slewing and pitching its shoulder about the boot posture, at the video rate
    (``still``: at rest, as while an operator looks at the screen: only the snow and the
    noise change)."""
    from emulator.config import EmulatorConfig
    from emulator.world import geometry as geo
    from emulator.world.meshes import SceneState
    from protocol.config import load_section

    config = load_section("emulator", EmulatorConfig)
    tool = geo.initial_tool_pose(config.scene)
    boot = np.radians(config.initial_positions_deg)
    states = []
    for i in range(frames):
        t = i / FPS
        t_arm = 0.0 if still else t
        q = boot.copy()
        q[0] += 0.3 * math.sin(0.4 * t_arm)
        q[1] += 0.1 * math.sin(0.3 * t_arm)
        states.append(SceneState(t, q.tolist(), 0.03, 1.0, tool).to_dict())
    return states


def _measure(
    backend: str, frames: int, options: dict | None = None, still: bool = False
) -> tuple[list[float], list[float]]:
    """Wall and CPU time (ms) of each camera frame rendered with ``backend`` (and the
    renderer's keyword ``options``; ``still``: the arm at rest)."""
    import cv2

    from emulator.cameras import make_renderers, renderer_config
    from emulator.config import EmulatorConfig
    from protocol.cameras import Cameras
    from protocol.config import load_section

    config = load_section("emulator", EmulatorConfig)
    cameras = load_section("cameras", Cameras)
    wanted = "gl" if backend != "numpy" else "numpy"
    names, render = make_renderers(
        renderer_config(config.scene, cameras, config.look, wanted, options)
    )
    params = [int(cv2.IMWRITE_JPEG_QUALITY), JPEG_QUALITY]
    wall, cpu = [], []
    for i, state in enumerate(_states(frames + WARM_UP, still)):
        for name in names:
            start, start_cpu = time.perf_counter(), time.process_time()
            cv2.imencode(".jpg", render(state, name), params)
            if i >= WARM_UP:
                wall.append((time.perf_counter() - start) * 1e3)
                cpu.append((time.process_time() - start_cpu) * 1e3)
    return wall, cpu


if __name__ == "__main__":
    print(render_figures())
