"""The GL renderer's own parts: the distortion map, the still layer, the seabed's grain,
many primitives, and the choice between GL and the NumPy fallback."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from emulator.render import backends
from emulator.render.distortion import DistortionMap, pixel_rays, reprojection_error
from emulator.render.underwater import UnderwaterLook

from .conftest import STRONG, Part, facing, gl_missing, opencv_project, point_at_pixel, translation

MAP_TOLERANCE_PX = 1e-6  # the map's rays, projected by OpenCV, land on their pixels
PROJECTION_TOLERANCE_PX = 1e-4  # GL's clip-space matrix against the pinhole formula (float)
SEABED_Z_M = -0.9
GRAIN_MIN_STD = 2.0  # 8-bit units: the seabed's grain is visible...
PLAIN_MAX_STD = 0.01  # ...and absent from the plain look

needs_gl = pytest.mark.skipif(gl_missing() is not None, reason=f"GL: {gl_missing()}")


@pytest.mark.parametrize("camera", ["left", "strong", "hd"])
def test_the_distortion_map_inverts_opencvs_projection(rig_cameras, hd, camera):
    calibration = {"left": rig_cameras.left, "strong": STRONG, "hd": hd}[camera]
    rays = pixel_rays(calibration)
    assert reprojection_error(calibration, rays) < MAP_TOLERANCE_PX
    # and the pinhole holds every pixel's ray, with room for bilinear taps
    distortion = DistortionMap(calibration, supersample=2)
    p = distortion.pinhole
    assert distortion.map_x.min() >= 1 and distortion.map_x.max() <= p.width - 2
    assert distortion.map_y.min() >= 1 and distortion.map_y.max() <= p.height - 2
    u, v = 100, 50
    expected = p.project(np.array([[*rays[v, u], 1.0]]))[0]
    assert distortion.map_x[v, u] == pytest.approx(expected[0], abs=1e-3)
    assert distortion.map_y[v, u] == pytest.approx(expected[1], abs=1e-3)


def test_the_gl_projection_matrix_is_the_pinhole(rig_cameras):
    p = DistortionMap(rig_cameras.left).pinhole
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(0.3, 5.0, 50)])
    clip = np.column_stack([points, np.ones(50)]) @ p.projection(0.05, 200.0).T
    ndc = clip[:, :3] / clip[:, 3:]
    window = np.column_stack([(ndc[:, 0] + 1) / 2 * p.width, (ndc[:, 1] + 1) / 2 * p.height])
    assert np.abs(window - 0.5 - p.project(points)).max() < PROJECTION_TOLERANCE_PX
    assert (np.abs(ndc[:, 2]) <= 1.0).all()


def scene_with_a_moving_box(calibration, x_m: float) -> list[Part]:
    seabed = Part("plane", (4.0, 4.0), translation((1.5, 0.0, SEABED_Z_M)), (0.7, 0.6, 0.4))
    post = Part("cylinder", (0.05, 0.4), translation((1.3, 0.3, SEABED_Z_M + 0.2)), (0.8, 0.2, 0.2))
    centre = point_at_pixel(calibration, (300 + 400 * x_m, 240), 1.4)
    box = Part("box", (0.15, 0.15, 0.15), facing(calibration, centre), (0.9, 0.9, 0.2), "box")
    return [seabed, post, box]


@needs_gl
def test_the_still_layer_gives_the_frame_a_fresh_renderer_gives(rig_cameras):
    from emulator.render.gl import GLRenderer

    calibration = rig_cameras.left
    kept = GLRenderer(calibration, seed=2)
    for i, x in enumerate([0.0, 0.05, 0.1, 0.1, 0.1, 0.2]):  # moves, stops, moves again
        frame = kept.render(scene_with_a_moving_box(calibration, x), 0.1 * i)
    fresh = GLRenderer(calibration, seed=2).render(scene_with_a_moving_box(calibration, 0.2), 0.5)
    np.testing.assert_array_equal(frame, fresh)


SEABED_ROWS, SEABED_COLUMNS = slice(300, 460), slice(40, 600)  # the seabed, in the left view


@needs_gl
def test_the_seabed_reads_as_sediment_stable_over_time(rig_cameras):
    from emulator.render.gl import GLRenderer

    calibration = rig_cameras.left
    seabed = Part("plane", (8.0, 8.0), translation((2.0, 0.0, SEABED_Z_M)), (0.7, 0.6, 0.4))
    seabed = Part(seabed.shape, seabed.size, seabed.pose, seabed.rgb, "seabed")
    quiet = {"noise_sigma": 0.0, "marine_snow": 0, "vignetting": 0.0, "backscatter": 0.0}
    look = UnderwaterLook.model_validate({**UnderwaterLook().model_dump(), **quiet})
    rows, cols = SEABED_ROWS, SEABED_COLUMNS
    renderer = GLRenderer(calibration, look)
    grainy = renderer.render([seabed], 0.0)
    assert np.array_equal(grainy, renderer.render([seabed], 7.5))  # the grain does not move
    smooth = cv2.GaussianBlur(grainy, (0, 0), 12.0).astype(float)
    assert (grainy[rows, cols] - smooth[rows, cols]).std() > GRAIN_MIN_STD
    plain = GLRenderer(calibration, UnderwaterLook.plain()).render([seabed])
    assert plain[rows, cols].astype(float).std(axis=(0, 1)).max() < PLAIN_MAX_STD
    assert (
        np.abs(plain[400, 320].astype(int) - np.round(255 * np.array(seabed.rgb[::-1]))).max() <= 1
    )


@needs_gl
def test_more_primitives_than_one_draw_call_holds_are_all_drawn(rig_cameras):
    from emulator.render.gl import GLRenderer
    from emulator.render.gl_shaders import MAX_PARTS

    calibration = rig_cameras.left
    us, vs = np.meshgrid(np.linspace(30, 610, 15), np.linspace(30, 450, 12))
    centres = [
        point_at_pixel(calibration, (u, v), 1.2)
        for u, v in zip(us.ravel(), vs.ravel(), strict=True)
    ]
    assert len(centres) > MAX_PARTS
    parts = [Part("box", (0.02,) * 3, facing(calibration, c), (1, 0, 0)) for c in centres]
    image = GLRenderer(calibration, UnderwaterLook.plain()).render(parts)
    at = np.round(opencv_project(calibration, centres)).astype(int)
    assert (image[at[:, 1], at[:, 0]] == [0, 0, 255]).all()


def test_the_numpy_renderer_can_be_asked_for(monkeypatch):
    monkeypatch.setenv(backends.RENDERER_ENV, "numpy")
    assert backends.choose().backend == backends.NUMPY
    assert backends.choose("auto").backend in (backends.GL, backends.NUMPY)


def test_without_gl_auto_falls_back_and_gl_fails_loudly(monkeypatch):
    monkeypatch.setattr(backends, "gl_unavailable", lambda: "no OpenGL context through EGL (x)")
    choice = backends.choose("auto")
    assert choice.backend == backends.NUMPY and "no OpenGL context" in choice.reason
    with pytest.raises(RuntimeError, match="asked for"):
        backends.choose("gl")
    with pytest.raises(ValueError, match="expected one of"):
        backends.choose("vulkan")


def test_the_render_factory_says_which_renderer_runs(monkeypatch, caplog):
    from emulator.cameras import make_renderers, renderer_config
    from emulator.config import EmulatorConfig
    from protocol.cameras import Cameras
    from protocol.config import load_section

    monkeypatch.setattr(backends, "gl_unavailable", lambda: "moderngl cannot be imported (x)")
    config = load_section("emulator", EmulatorConfig)
    cameras = load_section("cameras", Cameras)
    with caplog.at_level(logging.INFO, logger="emulator.cameras"):
        names, _ = make_renderers(renderer_config(config.scene, cameras, config.look))
    lines = [r.getMessage() for r in caplog.records if "camera renderer" in r.getMessage()]
    assert lines == ["camera renderer: numpy (fallback: moderngl cannot be imported (x))"]
    assert list(names) == ["left", "right"]


def test_a_changed_pose_is_drawn_anew_and_an_unchanged_one_as_before():
    """The camera process keeps the scene's solids while the pose stays the same; any
    change of pose (here the jaw alone) must still be drawn. Oracle: a renderer that
    has drawn nothing before."""
    from emulator.cameras import make_renderers, renderer_config
    from emulator.config import EmulatorConfig
    from emulator.world import geometry as geo
    from emulator.world.meshes import SceneState
    from protocol.cameras import Cameras
    from protocol.config import load_section

    config = load_section("emulator", EmulatorConfig)
    cameras = load_section("cameras", Cameras)
    made = renderer_config(config.scene, cameras, config.look, "numpy")
    tool = geo.initial_tool_pose(config.scene)
    q = (0.0, 0.5, -1.2, 0.7, 0.0, 0.0)  # the jaw in the left camera's view
    first = SceneState(1.0, q, 0.0, 1.0, tool).to_dict()
    wide = SceneState(1.05, q, 0.04, 1.0, tool).to_dict()  # only the jaw differs
    later = SceneState(1.10, q, 0.04, 1.0, tool).to_dict()  # only the time differs

    _, kept = make_renderers(made)
    kept(first, "left")
    after_jaw, after_time = kept(wide, "left"), kept(later, "left")
    _, fresh = make_renderers(made)
    assert np.array_equal(after_jaw, fresh(wide, "left"))
    assert np.array_equal(after_time, fresh(later, "left"))
    closed = SceneState(1.05, q, 0.0, 1.0, tool).to_dict()
    _, other = make_renderers(made)
    assert not np.array_equal(other(closed, "left"), after_jaw), "the jaw is not in view"


@pytest.mark.parametrize(("shape", "size"), [("box", (0.3, 0.2, 0.9)), ("cylinder", (0.05, 0.6))])
def test_every_face_of_a_solid_winds_counter_clockwise_seen_from_outside(shape, size):
    """So that culling the faces turned away from the camera keeps the ones it sees.
    Oracle: the solid is convex about its origin, so outside is away from the origin."""
    from emulator.render.gl_meshes import triangles

    positions, _ = triangles(shape, size)
    corners = positions.reshape(-1, 3, 3).astype(float)
    winding = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    assert (np.einsum("ij,ij->i", winding, corners.mean(axis=1)) > 0.0).all()


@needs_gl
def test_culling_the_faces_a_solid_turns_away_changes_no_pixel(rig_cameras, monkeypatch):
    import moderngl

    from emulator.render.gl import GLRenderer

    calibration = rig_cameras.left
    parts = scene_with_a_moving_box(calibration, 0.1)
    rod = Part("cylinder", (0.05, 1.0), facing(calibration, parts[-1].pose[:3, 3]), (1, 1, 1))
    parts.append(rod)
    culled = GLRenderer(calibration, seed=1).render(parts, 0.2)
    whole = GLRenderer(calibration, seed=1)
    ctx = whole.gl.ctx
    enable = ctx.enable
    monkeypatch.setattr(ctx, "enable", lambda flags: enable(flags & ~moderngl.CULL_FACE))
    np.testing.assert_array_equal(culled, whole.render(parts, 0.2))


@needs_gl
def test_frames_of_an_arm_in_motion_are_those_a_fresh_renderer_draws():
    """The arm sweeping shoulder and elbow, so that the regions drawn and read anew change
    shape from frame to frame (joined boxes, boxes split again, rows left behind): every
    checked frame equals what a renderer that has drawn nothing before gives for it."""
    from emulator.cameras import make_renderers, renderer_config
    from emulator.config import EmulatorConfig
    from emulator.world import geometry as geo
    from emulator.world.meshes import SceneState
    from protocol.cameras import Cameras
    from protocol.config import load_section

    config = load_section("emulator", EmulatorConfig)
    made = renderer_config(config.scene, load_section("cameras", Cameras), config.look, "gl")
    tool = geo.initial_tool_pose(config.scene)

    def state(k: int) -> dict:
        t = 0.05 * k
        q = (0.4 * np.sin(2.0 * t), 0.35 + 0.2 * np.sin(1.3 * t), -1.0, 0.6, 0.0, 0.2)
        return SceneState(t, q, 0.03, 1.0, tool).to_dict()

    _, kept = make_renderers(made)
    for k in range(24):
        frame = kept(state(k), "left")
        if k in (5, 13, 23):
            _, fresh = make_renderers(made)
            np.testing.assert_array_equal(frame, fresh(state(k), "left"), err_msg=f"frame {k}")
