"""The GL renderer's lens pass on the GPU against OpenCV: the same pinhole view, warped by
`cv2.remap` with the same precomputed map and finished by `underwater.finish`."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from emulator.render.underwater import UnderwaterLook, finish

from .conftest import STRONG, Part, facing, gl_missing, point_at_pixel, translation
from .test_gl import scene_with_a_moving_box

needs_gl = pytest.mark.skipif(gl_missing() is not None, reason=f"GL: {gl_missing()}")

# The sampler's bilinear weights (llvmpipe: 1/256) are finer than cv2.remap's (1/32): on a
# hard edge of contrast c a pixel may differ by up to c/32 (< 8 units); elsewhere by 1.
EDGE_MAX_DIFF = 8
MEAN_MAX_DIFF = 0.05  # 8-bit units over the whole image
FLAT_SHARE = 0.99  # pixels within 1 unit of OpenCV's


def busy_scene(calibration) -> list[Part]:
    """Edges everywhere, to the corners (where the distortion is largest)."""
    parts = scene_with_a_moving_box(calibration, 0.1)
    us, vs = np.meshgrid(np.linspace(20, 620, 9), np.linspace(20, 460, 7))
    for i, (u, v) in enumerate(zip(us.ravel(), vs.ravel(), strict=True)):
        centre = point_at_pixel(calibration, (u, v), 1.0 + 0.05 * (i % 5))
        rgb = ((i * 37) % 255 / 255, (i * 91) % 255 / 255, (i * 53) % 255 / 255)
        parts.append(Part("box", (0.04, 0.03, 0.02), facing(calibration, centre), rgb))
    parts.append(Part("cylinder", (0.02, 3.0), translation((1.2, -0.2, -0.5)), (1, 1, 1)))
    return parts


def cpu_lens(renderer, look: UnderwaterLook, time_s: float) -> np.ndarray:
    """The last frame's pinhole view through cv2.remap and `finish`: the CPU's result."""
    warped = cv2.cvtColor(renderer.distortion.apply(renderer.pinhole_image()), cv2.COLOR_BGRA2BGR)
    return finish(warped, renderer.backdrop, renderer._noise, time_s)


def assert_close(gpu: np.ndarray, cpu: np.ndarray) -> None:
    diff = np.abs(gpu.astype(int) - cpu.astype(int))
    assert diff.max() <= EDGE_MAX_DIFF
    assert diff.mean() < MEAN_MAX_DIFF
    assert (diff <= 1).mean() > FLAT_SHARE


@needs_gl
@pytest.mark.parametrize("camera", ["left", "strong"])
def test_the_gpu_lens_is_cv2_remap_of_the_same_pinhole_view(rig_cameras, camera):
    from emulator.render.gl import GLRenderer

    calibration = {"left": rig_cameras.left, "strong": STRONG}[camera]
    look = UnderwaterLook.plain()
    renderer = GLRenderer(calibration, look, gpu_lens=True)
    gpu = renderer.render(busy_scene(calibration))
    cpu = cpu_lens(renderer, look, 0.0)
    assert (cpu != cpu[0, 0]).any(axis=2).mean() > 0.2  # there is something to compare
    assert_close(gpu, cpu)


@needs_gl
def test_the_gpu_look_is_finish_of_the_same_image(rig_cameras):
    from emulator.render.gl import GLRenderer

    calibration, look = rig_cameras.left, UnderwaterLook()  # veil, vignetting, noise, snow
    renderer = GLRenderer(calibration, look, seed=4, gpu_lens=True)
    for time_s in (0.0, 0.35):  # each frame its own window of the noise
        gpu = renderer.render(busy_scene(calibration), time_s)
        assert_close(gpu, cpu_lens(renderer, look, time_s))


@needs_gl
def test_the_gpu_and_cpu_lens_paths_give_the_same_plain_flat_colours(rig_cameras):
    from emulator.render.gl import GLRenderer

    calibration = rig_cameras.left
    parts = scene_with_a_moving_box(calibration, 0.0)
    gpu = GLRenderer(calibration, UnderwaterLook.plain(), gpu_lens=True).render(parts)
    cpu = GLRenderer(calibration, UnderwaterLook.plain()).render(parts)
    box = np.round(255 * np.array(parts[-1].rgb[::-1]))
    assert np.abs(gpu[240, 300] - box).max() <= 1 and np.abs(cpu[240, 300] - box).max() <= 1
    assert_close(gpu, cpu)


@needs_gl
def test_a_frame_where_nothing_moved_is_the_frame_a_fresh_renderer_gives(rig_cameras):
    from emulator.render.gl import GLRenderer

    calibration, look = rig_cameras.left, UnderwaterLook()  # snow depth tested, noise
    parts = busy_scene(calibration)
    kept = GLRenderer(calibration, look, seed=5)
    kept.render(parts, 0.0)
    assert not kept._layer.moving(parts, kept._parts(parts)).any()  # the still path is taken
    again = kept.render(parts, 0.4)  # the still layer's colour and its own depth
    fresh = GLRenderer(calibration, look, seed=5).render(parts, 0.4)
    np.testing.assert_array_equal(again, fresh)
    assert (again != kept.render(parts, 0.45)).any()  # snow and noise still change


def test_finish_adds_the_noise_exactly_as_saturated_int16(rig_cameras):
    from emulator.render.projection import Lens
    from emulator.render.underwater import SensorNoise, backdrop

    calibration = rig_cameras.left
    look = UnderwaterLook(noise_sigma=20.0)  # large: many sums saturate at 0 and 255
    drop = backdrop(look, Lens(calibration), calibration.R_base_camera())
    noise = SensorNoise(calibration.height, calibration.width, look.noise_sigma, seed=1)
    image = np.random.default_rng(2).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    veiled = cv2.add(cv2.multiply(image, drop.gain_u8, scale=1.0 / 255.0), drop.offset_u8)
    expected = np.clip(veiled.astype(int) + noise.window_i16(0.7), 0, 255)
    np.testing.assert_array_equal(finish(image, drop, noise, 0.7), expected)


@needs_gl
def test_snow_behind_the_scene_is_hidden_and_in_front_of_it_is_seen(rig_cameras):
    from emulator.render.gl import GLRenderer

    calibration = rig_cameras.left
    depth_m = 0.7  # inside the snow's box (0.2 .. 1.2 m)
    centre = point_at_pixel(calibration, (calibration.cx, calibration.cy), depth_m)
    wall = Part("plane", (6.0, 6.0), facing(calibration, centre), (0.5, 0.5, 0.5))
    renderer = GLRenderer(calibration, UnderwaterLook(marine_snow=800), seed=6)
    renderer.render([wall], 0.0)
    particles = renderer._snow.positions(0.0)
    clear = np.abs(particles[:, 2] - depth_m) > 1e-3  # the wall is the plane z = depth_m
    seen = renderer._probe.unhidden(renderer._still_depth, particles[clear])
    expected = particles[clear, 2] < depth_m
    assert 0.2 < expected.mean() < 0.8
    np.testing.assert_array_equal(seen, expected)


@needs_gl
@pytest.mark.parametrize("pixel", [(320, 240), (30, 25), (610, 455)])
def test_a_moved_box_is_bent_anew_wherever_it_changes_the_image(pixel):
    from emulator.render.gl import GLRenderer

    calibration = STRONG  # the largest distortion: the corners bend most
    look = UnderwaterLook.plain()

    def scene(shift_px: float) -> list[Part]:
        centre = point_at_pixel(calibration, (pixel[0] + shift_px, pixel[1]), 1.0)
        post = point_at_pixel(calibration, (320, 100), 1.5)
        return [
            Part("box", (0.3, 0.3, 0.3), facing(calibration, post), (0.2, 0.2, 0.9)),
            Part("box", (0.08, 0.06, 0.05), facing(calibration, centre), (0.9, 0.9, 0.2)),
        ]

    kept = GLRenderer(calibration, look)
    first = kept.render(scene(0.0))
    moved = kept.render(scene(6.0))  # the still layer holds the post only
    moved_parts = kept._parts(scene(6.0))
    bands = kept._dirty.pinhole_bands(scene(6.0), moved_parts, np.array([False, True]))
    rects = kept._dirty.rects(bands)
    assert sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in rects) < 0.2 * 640 * 480  # a part
    np.testing.assert_array_equal(moved, GLRenderer(calibration, look).render(scene(6.0)))
    assert (moved != first).any()


@needs_gl
def test_a_long_diagonal_part_is_bent_anew_in_a_fraction_of_its_bounding_rectangle(rig_cameras):
    from emulator.render.gl import GLRenderer

    calibration, look = rig_cameras.left, UnderwaterLook.plain()

    def scene(shift_px: float) -> list[Part]:
        ends = [
            point_at_pixel(calibration, (u + shift_px, v), 1.3) for u, v in ((60, 60), (580, 420))
        ]
        axis = ends[1] - ends[0]
        pose = facing(calibration, (ends[0] + ends[1]) / 2.0)
        z = axis / np.linalg.norm(axis)  # the cylinder's length along the diagonal
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        rod = Part("cylinder", (0.02, float(np.linalg.norm(axis))), pose, (0.9, 0.9, 0.2))
        return [*scene_with_a_moving_box(calibration, 0.0)[:2], rod]

    kept = GLRenderer(calibration, look)
    kept.render(scene(0.0))
    moved = kept.render(scene(5.0))
    np.testing.assert_array_equal(moved, GLRenderer(calibration, look).render(scene(5.0)))
    parts = kept._parts(scene(5.0))
    rects = kept._dirty.rects(
        kept._dirty.pinhole_bands(scene(5.0), parts, np.array([0, 0, 1], bool))
    )
    assert sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in rects) < 0.5 * 520 * 360
