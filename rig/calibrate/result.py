"""From the views to the files: solve, then write the section, the camera_info files,
the report and the coverage picture."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from backend.calibration import CalibrationError
from backend.calibration.handeye import HandEye, matrix, solve_hand_eye
from backend.calibration.intrinsics import Intrinsics, Stereo, calibrate_camera, calibrate_stereo
from backend.calibration.output import camera_calibration, camera_info_yaml, cameras_toml
from backend.calibration.report import coverage_image, differences
from protocol.cameras import Cameras

from .session import HandEyeViews, Views


@dataclass
class Calibration:
    cameras: Cameras
    stereo: Stereo
    hand_eye: HandEye | None
    pose_source: str


def solve(
    views: Views, hand_eye: HandEyeViews | None, reference: Cameras, *, fix_k3: bool = False
) -> Calibration:
    """Intrinsics per camera, the stereo pair (intrinsics refined with it), and with
    hand-eye views the pair's pose in the base; without them, the left camera's pose is
    ``reference``'s and the right's follows from the stereo extrinsics."""
    size = views.size
    if size is None:
        raise CalibrationError("no views: the cameras gave no frame with the board")
    left = calibrate_camera([p[0] for p in views.pairs], size, name="left", fix_k3=fix_k3)
    right = calibrate_camera([p[1] for p in views.pairs], size, name="right", fix_k3=fix_k3)
    stereo = calibrate_stereo(views.pairs, left, right, refine=True, fix_k3=fix_k3)
    result = None
    if hand_eye is not None:
        result = solve_hand_eye(hand_eye.tcp_poses, hand_eye.views.pairs, stereo)
        T_left, T_right = result.T_base_left, result.T_base_right
        source = "hand-eye (the board in the jaw, the arm's joint feedback and FK)"
    else:
        T_left = reference.left.T_base_camera()
        T_right = T_left @ np.linalg.inv(matrix(stereo.R, stereo.T))
        source = "left camera's pose as configured; the right's from the stereo extrinsics"
    left_camera = camera_calibration(size, stereo.left.K, stereo.left.dist, T_left)
    right_camera = camera_calibration(size, stereo.right.K, stereo.right.dist, T_right)
    cameras = Cameras(  # the cameras are read where they were
        left=left_camera.model_copy(update={"source": reference.left.source}),
        right=right_camera.model_copy(update={"source": reference.right.source}),
    )
    return Calibration(cameras, stereo, result, source)


def _camera(intrinsics: Intrinsics) -> dict[str, Any]:
    return {
        "views": len(intrinsics.views),
        "rms_px": intrinsics.rms_px,
        "K": intrinsics.K.tolist(),
        "distortion": intrinsics.dist.tolist(),
        "std_fx_fy_cx_cy_px": intrinsics.std_K.tolist(),
        "view_rms_px": dict(zip(intrinsics.views, intrinsics.view_rms_px, strict=True)),
    }


def report(calibration: Calibration, reference: Cameras, hand_eye: HandEyeViews | None) -> dict:
    """The report as JSON-ready data: every figure, residuals per view, and how far the
    result lies from ``reference`` (the configured [cameras])."""
    stereo = calibration.stereo
    out: dict[str, Any] = {
        "intrinsics": {"left": _camera(stereo.left), "right": _camera(stereo.right)},
        "stereo": {
            "views": len(stereo.views),
            "rms_px": stereo.rms_px,
            "R": stereo.R.tolist(),
            "T_m": stereo.T.tolist(),
            "baseline_m": float(np.linalg.norm(stereo.T)),
            "view_rms_px": dict(zip(stereo.views, stereo.view_rms_px, strict=True)),
        },
        "pose_source": calibration.pose_source,
        "difference_from_configured": differences(calibration.cameras, reference),
    }
    he = calibration.hand_eye
    if he is not None and hand_eye is not None:
        out["hand_eye"] = {
            "poses": he.motion.poses,
            "largest_rotation_deg": he.motion.largest_rotation_deg,
            "axis_spread": he.motion.axis_spread,
            "rms_px": he.rms_px,
            "view_rms_px": he.view_rms_px,
            "T_tcp_board": he.T_tcp_board.tolist(),
            "joints_deg": [np.degrees(q).tolist() for q in hand_eye.joints],
            "watchdog_recoveries": hand_eye.watchdog_recoveries,
            "closed_form_left_position_m": he.closed_form_T_base_left[:3, 3].tolist(),
        }
    return out


def write(
    out_dir: Path,
    calibration: Calibration,
    views: Views,
    summary: dict,
    hand_eye: HandEyeViews | None,
) -> list[Path]:
    """Every output file into ``out_dir``; the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    comment = f"uw3hil calibrate: camera poses from the {calibration.pose_source}"
    texts = {
        "cameras.toml": cameras_toml(calibration.cameras, comment),
        "backend-cameras.toml": cameras_toml(calibration.cameras, comment, "backend.cameras"),
        "left.yaml": camera_info_yaml(calibration.cameras.left, "left"),
        "right.yaml": camera_info_yaml(calibration.cameras.right, "right"),
        "report.json": json.dumps(summary, indent=2),
    }
    paths = []
    for name, text in texts.items():
        path = out_dir / name
        path.write_text(text)
        paths.append(path)
    record = {
        "image_size": list(views.size),
        "views": [_pair_json(p) for p in views.pairs],
        "hand_eye": None
        if hand_eye is None
        else {
            "joints_rad": [q.tolist() for q in hand_eye.joints],
            "tcp_poses": [T.tolist() for T in hand_eye.tcp_poses],
            "views": [_pair_json(p) for p in hand_eye.views.pairs],
        },
    }
    detections = out_dir / "views.json"
    detections.write_text(json.dumps(record))
    paths.append(detections)
    pairs = list(views.pairs) + (list(hand_eye.views.pairs) if hand_eye else [])
    picture = out_dir / "coverage.png"
    cv2.imwrite(str(picture), coverage_image(pairs, views.size))
    return [*paths, picture]


def _pair_json(pair) -> list:
    return [
        None if d is None else {"ids": d.ids.tolist(), "pixels": d.pixels.tolist(), "full": d.full}
        for d in pair
    ]


def summary_lines(calibration: Calibration, summary: dict) -> list[str]:
    """A few lines for the terminal."""
    lines = []
    for name in ("left", "right"):
        c = getattr(calibration.cameras, name)
        figures = summary["intrinsics"][name]
        lines.append(
            f"{name}: fx {c.fx:.2f} fy {c.fy:.2f} cx {c.cx:.2f} cy {c.cy:.2f} px, "
            f"k1 {c.distortion[0]:.4f} k2 {c.distortion[1]:.4f}; {figures['views']} views, "
            f"RMS {figures['rms_px']:.3f} px"
        )
    stereo = summary["stereo"]
    lines.append(
        f"stereo: baseline {1000 * stereo['baseline_m']:.1f} mm, {stereo['views']} views, "
        f"RMS {stereo['rms_px']:.3f} px"
    )
    if "hand_eye" in summary:
        he = summary["hand_eye"]
        lines.append(
            f"hand-eye: {he['poses']} arm poses (largest turn {he['largest_rotation_deg']:.1f} "
            f"deg, axis spread {he['axis_spread']:.2f}), RMS {he['rms_px']:.3f} px"
        )
    for name in ("left", "right"):
        c = getattr(calibration.cameras, name)
        lines.append(f"{name} camera in the base: position {np.round(c.position_m, 4).tolist()} m")
    return lines
