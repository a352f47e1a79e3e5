"""What a calibration says about itself: the figures, the per-view residuals, where the
board was seen (a coverage picture), and how far the result lies from another
calibration (the configured one, or the last)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from protocol.cameras import CameraCalibration, Cameras

from .detect import Detection

COVERAGE_BACKGROUND = 24
LABEL_PX = 28


def angle_deg(R: np.ndarray) -> float:
    return math.degrees(float(np.linalg.norm(Rotation.from_matrix(R).as_rotvec())))


def differences(result: Cameras, reference: Cameras) -> dict[str, Any]:
    """Per camera and for the pair: how far ``result`` lies from ``reference`` (focal
    lengths in %, principal point px, distortion, pose mm and deg; the right camera's
    pose in the left's, mm and deg)."""
    out: dict[str, Any] = {}
    for name in ("left", "right"):
        a: CameraCalibration = getattr(result, name)
        b: CameraCalibration = getattr(reference, name)
        pose = np.linalg.inv(b.T_base_camera()) @ a.T_base_camera()
        out[name] = {
            "fx_pct": 100.0 * (a.fx / b.fx - 1.0),
            "fy_pct": 100.0 * (a.fy / b.fy - 1.0),
            "cx_px": a.cx - b.cx,
            "cy_px": a.cy - b.cy,
            "distortion": [x - y for x, y in zip(a.distortion, b.distortion, strict=True)],
            "position_mm": 1000.0 * float(np.linalg.norm(a.t_base_camera() - b.t_base_camera())),
            "rotation_deg": angle_deg(pose[:3, :3]),
        }

    def pair(c: Cameras) -> np.ndarray:
        return np.linalg.inv(c.right.T_base_camera()) @ c.left.T_base_camera()

    d = np.linalg.inv(pair(reference)) @ pair(result)
    out["stereo"] = {
        "translation_mm": 1000.0
        * float(np.linalg.norm(pair(result)[:3, 3] - pair(reference)[:3, 3])),
        "rotation_deg": angle_deg(d[:3, :3]),
    }
    return out


def coverage_image(
    views: Sequence[tuple[Detection | None, Detection | None]], size: tuple[int, int]
) -> np.ndarray:
    """Both images side by side (left | right), every view's corners drawn where they were
    seen, each view its own colour with its outline: where the calibration has data."""
    width, height = size
    panels = []
    colours = _colours(len(views))
    for side in (0, 1):
        panel = np.full((height + LABEL_PX, width, 3), COVERAGE_BACKGROUND, np.uint8)
        image = panel[LABEL_PX:]
        cv2.rectangle(image, (0, 0), (width - 1, height - 1), (90, 90, 90), 1)
        seen = 0
        for k, pair in enumerate(views):
            detection = pair[side]
            if detection is None:
                continue
            seen += 1
            points = detection.pixels.astype(np.float32)
            hull = cv2.convexHull(points).astype(np.int32)
            cv2.polylines(image, [hull], True, colours[k], 1, cv2.LINE_AA)
            for u, v in points:
                cv2.circle(
                    image, (round(float(u)), round(float(v))), 2, colours[k], -1, cv2.LINE_AA
                )
        label = f"{('left', 'right')[side]}: board seen in {seen} view(s)"
        cv2.putText(panel, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (230, 230, 230), 1)
        panels.append(panel)
    gap = np.full((height + LABEL_PX, 8, 3), 0, np.uint8)
    return np.hstack([panels[0], gap, panels[1]])


def _colours(count: int) -> list[tuple[int, int, int]]:
    hues = np.linspace(0, 179, max(count, 1), endpoint=False).astype(np.uint8)
    hsv = np.stack([hues, np.full_like(hues, 220), np.full_like(hues, 255)], axis=-1)
    bgr = cv2.cvtColor(hsv.reshape(-1, 1, 3), cv2.COLOR_HSV2BGR).reshape(-1, 3)
    return [tuple(int(c) for c in colour) for colour in bgr]
