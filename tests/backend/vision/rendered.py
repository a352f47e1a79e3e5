"""Frames of the default scene rendered by the emulator's renderers, as the cameras send
them (JPEG, quality 80), and the true images of the tool's handle: its silhouette lines
and its axis, projected by cv2.projectPoints from the scene's geometry."""

from __future__ import annotations

import functools

import cv2
import numpy as np

from protocol.cameras import Cameras
from protocol.config import load_section
from rig.scenes import project

# The arm slewed 60 deg aside: in the boot posture it hides the handle from the left camera.
ARM_ASIDE_DEG = (-60.0, 20.0, -60.0, 40.0, 0.0, 0.0)
TIME_S = 2.0
JPEG_QUALITY = 80
SIDES = ("left", "right")


@functools.cache
def cameras() -> Cameras:
    return load_section("cameras", Cameras)


@functools.cache
def gl_missing() -> str | None:
    from emulator.render.backends import gl_unavailable

    return gl_unavailable()


@functools.cache
def frames(backend: str) -> dict[str, np.ndarray]:
    """Both views of the default scene, the tool resting in its bucket (BGR, decoded JPEG)."""
    from emulator.cameras import make_renderers, renderer_config
    from emulator.config import EmulatorConfig
    from emulator.world import geometry as geo
    from emulator.world.meshes import SceneState

    config = load_section("emulator", EmulatorConfig)
    names, render = make_renderers(
        renderer_config(config.scene, cameras(), config.look, "gl" if backend == "gl" else backend)
    )
    state = SceneState(
        TIME_S, np.radians(ARM_ASIDE_DEG).tolist(), 0.03, 1.0, geo.initial_tool_pose(config.scene)
    ).to_dict()
    out = {}
    for name in names:
        ok, jpeg = cv2.imencode(
            ".jpg", render(state, name), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
        )
        assert ok
        out[name] = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
    return out


@functools.cache
def handle() -> tuple[np.ndarray, np.ndarray, float, float]:
    """The handle's centre (m), unit axis, radius and length (m), base frame."""
    from emulator.config import EmulatorConfig
    from emulator.world import geometry as geo

    scene = load_section("emulator", EmulatorConfig).scene
    centre, axis = geo.handle_axis(scene.tool, geo.initial_tool_pose(scene))
    return centre, axis, scene.tool.handle.radius_m, scene.tool.handle.length_m


def handle_lines(side: str, samples: int = 29) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The handle's axis and its two silhouette lines in one view, each ``samples`` pixels
    from end to end: the generators where the planes through the camera's centre touch
    the bar (at cos = r / d around it, d the centre's distance from the axis)."""
    calibration = getattr(cameras(), side)
    centre, axis, radius, length = handle()
    to_camera = calibration.t_base_camera() - centre
    to_camera -= (to_camera @ axis) * axis
    distance = np.linalg.norm(to_camera)
    w = to_camera / distance
    e = np.cross(axis, w)
    cos = radius / distance
    sin = np.sqrt(1.0 - cos * cos)
    along = np.linspace(-length / 2, length / 2, samples)[:, None] * axis
    lines = [project(calibration, centre + along)]
    for sign in (1.0, -1.0):
        touch = centre + radius * (cos * w + sign * sin * e)
        lines.append(project(calibration, touch + along))
    return lines[0], lines[1], lines[2]


def distance_to_polyline(point, polyline: np.ndarray) -> float:
    """The distance (px) from a point to a polyline (N, 2)."""
    p = np.asarray(point, float)
    a, b = polyline[:-1], polyline[1:]
    d = b - a
    s = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return float(np.min(np.linalg.norm(p - a - s[:, None] * d, axis=1)))
