"""JPEG snapshots and the benchmark's synthetic scene."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from emulator.render.bench import bench_render, synthetic_scene
from emulator.render.geometry import to_camera
from emulator.render.snapshot import encode_jpeg

JPEG_MEAN_ERROR = 4.0  # 8-bit units, quality 90 on a rendered frame


@pytest.fixture
def frame(renderer_cls, rig_cameras) -> np.ndarray:
    return renderer_cls(rig_cameras.left).render(synthetic_scene(), 1.0)


def test_jpeg_decodes_back_to_the_frame(frame):
    data = encode_jpeg(frame, quality=90)
    assert data[:2] == b"\xff\xd8" and data[-2:] == b"\xff\xd9"
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == frame.shape
    assert np.abs(decoded.astype(float) - frame).mean() < JPEG_MEAN_ERROR
    assert len(encode_jpeg(frame, quality=30)) < len(data)


@pytest.mark.parametrize(
    ("image", "quality", "message"),
    [
        (np.zeros((4, 4, 3), np.uint8), 0, "quality"),
        (np.zeros((4, 4, 3), float), 80, "uint8"),
        (np.zeros((4, 4, 4), np.uint8), 80, r"\(H, W, 3\)"),
    ],
)
def test_bad_snapshot_input_is_refused(image, quality, message):
    with pytest.raises(ValueError, match=message):
        encode_jpeg(image, quality)


def test_the_bench_scene_is_the_advertised_size_and_runs(renderer_cls, rig_cameras):
    scene = synthetic_scene()
    renderer = renderer_cls(rig_cameras.left)
    assert 55 <= len(scene) <= 65
    assert 1200 <= to_camera(scene, renderer.T_camera_base).count <= 1800
    assert (
        bench_render(n=2, renderer_cls=renderer_cls) > 0.0
    )  # a smoke run: timing goals live in the benchmark itself
