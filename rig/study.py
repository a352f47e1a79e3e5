"""`uw3hil study estimation`: the paper's Table 1 protocol on the rig's cameras.

Three object points of known pose, 15 estimates each, from taps that are the exact
projections of the object's T, X and Y points plus Gaussian pixel noise (and, on request,
an error in the calibration the estimator believes). Errors per axis — x, y, z in mm,
roll, pitch, yaw in degrees (the rotation from the true to the estimated frame, as
intrinsic x-y-z angles) — as average-absolute and max-absolute, for the paper's method
(eq. 2's camera-1 sign test) and for this rig's two-camera sign vote, on the same taps.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from scipy.spatial.transform import Rotation

from backend.vision import Camera, DegenerateTaps, EstimationConfig, estimate_pose
from protocol.cameras import CameraCalibration, Cameras
from protocol.config import load_section

from .scenes import as_taps, ideal_taps, object_pose

AXES = ("x_mm", "y_mm", "z_mm", "roll_deg", "pitch_deg", "yaw_deg")
# Three object points of known pose in the work area, like the paper's three targets.
OBJECTS = {  # approach axes well off the cameras' viewing rays, normals off the baseline
    "P1": object_pose([1.45, 0.30, -0.80], [0.3, 0.2, -0.93], [0.9, -0.4, 0.2]),
    "P2": object_pose([1.60, -0.20, -0.95], [-0.2, 0.3, -0.93], [0.8, 0.55, 0.0]),
    "P3": object_pose([1.25, 0.05, -0.60], [0.5, -0.3, -0.81], [0.7, 0.6, 0.3]),
}
# Paper, Table 1 (Cho et al. 2021): ranges over its three points of the average-
# and max-absolute error, translation in mm, orientation in degrees.
PAPER = {
    "translation, worst axis": ("27.0-36.7", "60.9-70.6"),
    "translation, other axes": ("6.7-11.5 / 21.2-28.4", "17.5-30.9 / 42.8-69.5"),
    "orientation": ("2.3-11.3 / 1.9-8.3 / 0.5-0.9", "7.2-27.5 / 6.6-20.7 / 1.1-2.2"),
}
METHODS = {
    "paper (eq. 2)": EstimationConfig(sign_rule="paper"),
    "two-camera vote": EstimationConfig(),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="study", required=True, metavar="STUDY")
    p = sub.add_parser("estimation", help="the paper's Table 1 protocol")
    p.add_argument("--noise-px", type=float, default=2.0, help="tap noise, std dev in px")
    p.add_argument("--estimates", type=int, default=15, help="estimates per object point")
    p.add_argument(
        "--camera-position-error-mm",
        type=float,
        default=0.0,
        help="std dev of the believed camera position error, mm",
    )
    p.add_argument(
        "--camera-angle-error-deg",
        type=float,
        default=0.0,
        help="std dev of the believed camera orientation error, deg",
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def believed(
    calibration: CameraCalibration, position_mm: float, angle_deg: float, rng: np.random.Generator
) -> Camera:
    """The camera the estimator believes: the true one, perturbed by a calibration error."""
    if not position_mm and not angle_deg:
        return Camera(calibration)
    rotation = Rotation.from_rotvec(np.radians(rng.normal(0.0, angle_deg, 3)))
    R = rotation.as_matrix() @ calibration.R_base_camera()
    position = calibration.t_base_camera() + rng.normal(0.0, position_mm / 1000, 3)
    quaternion = Rotation.from_matrix(R).as_quat()
    return Camera(
        calibration.model_copy(
            update={
                "position_m": position.tolist(),
                "orientation_xyzw": quaternion.tolist(),
                "look_at_m": None,
            }
        )
    )


def errors(true_pose: np.ndarray, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    dp = (position - true_pose[:3, 3]) * 1000
    da = Rotation.from_matrix(true_pose[:3, :3].T @ rotation).as_euler("xyz", degrees=True)
    return np.concatenate([dp, da])


def run_study(args: argparse.Namespace) -> dict:
    cameras = load_section("cameras", Cameras)
    rng = np.random.default_rng(args.seed)
    left = believed(cameras.left, args.camera_position_error_mm, args.camera_angle_error_deg, rng)
    right = believed(cameras.right, args.camera_position_error_mm, args.camera_angle_error_deg, rng)
    results: dict = {}
    for name, pose in OBJECTS.items():
        samples = [ideal_taps(cameras, pose, args.noise_px, rng) for _ in range(args.estimates)]
        for method, config in METHODS.items():
            rows, refused = [], 0
            for raw in samples:  # the same taps for both methods
                taps = as_taps(raw)
                try:
                    estimate = estimate_pose(left, right, taps, config)
                except DegenerateTaps:
                    refused += 1
                    continue
                rows.append(np.abs(errors(pose, estimate.position, estimate.rotation)))
            table = np.array(rows) if rows else np.full((1, 6), np.nan)
            results.setdefault(method, {})[name] = {
                "avg_abs": dict(zip(AXES, np.round(table.mean(axis=0), 2).tolist(), strict=True)),
                "max_abs": dict(zip(AXES, np.round(table.max(axis=0), 2).tolist(), strict=True)),
                "refused": refused,
            }
    return results


def print_table(results: dict, args: argparse.Namespace) -> None:
    print(
        f"Estimation study: {len(OBJECTS)} points x {args.estimates} estimates, tap noise "
        f"{args.noise_px} px, calibration error {args.camera_position_error_mm} mm / "
        f"{args.camera_angle_error_deg} deg (avg-abs / max-abs)"
    )
    header = "method            point  " + "  ".join(f"{a:>13s}" for a in AXES) + "  refused"
    print(header)
    for method, points in results.items():
        for point, row in points.items():
            cells = "  ".join(f"{row['avg_abs'][a]:6.1f}/{row['max_abs'][a]:6.1f}" for a in AXES)
            print(f"{method:17s} {point:5s}  {cells}  {row['refused']:7d}")
    print("\nPaper, Table 1 (ranges over its three points; avg-abs and max-abs):")
    for what, (avg, worst) in PAPER.items():
        print(f"  {what:26s} avg {avg:28s} max {worst}")


def run(args: argparse.Namespace) -> int:
    results = run_study(args)
    if args.json:
        print(json.dumps(results))
    else:
        print_table(results, args)
    sys.stdout.flush()
    return 0
