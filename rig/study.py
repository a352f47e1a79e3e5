"""`uw3hil study estimation`: the paper's Table 1 protocol on the rig's cameras, and the
estimator's failure rates and the calibration of its uncertainty on random cases.

Table 1: three object points of known pose, 15 estimates each, from taps that are the
exact projections of the object's T, X and Y points plus Gaussian pixel noise (and, on
request, an error in the calibration the estimator believes). Errors per axis — x, y, z in
mm, roll, pitch, yaw in degrees (the rotation from the true to the estimated frame, as
intrinsic x-y-z angles) — as average-absolute and max-absolute, for each method on the
same taps.

Random cases: object poses drawn at random in the work area both of the rig's cameras see
(``--random-poses``), and random stereo rigs around random objects (``--random-rigs``),
each tapped once per noise level. For each method: how often it refuses, the position and
rotation errors' p50 and p95 over what it accepts, how many accepted estimates are more
than 45 deg off and how many are flipped (more than 90 deg), and how often the 95 % bounds
of the estimate's uncertainty (`backend.vision.uncertainty`, with the noise level as its
model) hold: T*'s ellipsoid, and each axis's cone.

The methods: the paper's eq. 2 (camera 1's sign test), the two-camera vote, the vote
with the uncertainty's refusals (`checked_estimate`: an axis's direction the noise could
flip, an axis uncertain beyond ``max_rotation_bound_deg``), and the vote refined by least
squares over all the taps (`checked.checked_refined`: from more than one start where the
plain estimate is unsure, refused where two fits explain the taps equally well), judged and
bounded by its own covariance ``(J^T J)^-1``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from backend.app import load_cameras
from backend.config import BackendConfig
from backend.vision import (
    Camera,
    DegenerateTaps,
    EstimationConfig,
    ImageTaps,
    Taps,
    estimate_pose,
    pose_uncertainty,
)
from backend.vision.checked import axis_angles, checked_refined
from backend.vision.taps import AxisTaps
from backend.vision.uncertainty import CHI2_3_95, refusal
from protocol.cameras import CameraCalibration, Cameras
from protocol.config import load_section

from .scenes import TAP_AXIS_LENGTH_M, as_taps, ideal_taps, object_pose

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
PAPER_RULE, VOTE, CHECKED = "paper (eq. 2)", "two-camera vote", "vote + uncertainty"
REFINED = "refined + uncertainty"
METHODS = (PAPER_RULE, VOTE, CHECKED, REFINED)
# Where the random objects lie: the work area in front of and below the arm's base that
# the rig's cameras look at (their look_at point is (1.4, 0, -0.9)).
WORK_AREA_M = ((1.1, -0.45, -1.2), (1.8, 0.45, -0.55))
MIN_DEPTH_M = 0.1
WIDE_DEG, FLIP_DEG = 45.0, 90.0
DRAWS = 1000  # tries to find a pose (or a rig) whose taps all lie in both images


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="study", required=True, metavar="STUDY")
    p = sub.add_parser("estimation", help="the paper's Table 1 protocol, and random cases")
    p.add_argument(
        "--noise-px",
        type=float,
        nargs="+",
        default=[2.0],
        help="tap noise levels, std dev in px (each is studied; e.g. 1 2 3)",
    )
    p.add_argument("--estimates", type=int, default=15, help="estimates per object point")
    p.add_argument(
        "--random-poses",
        type=int,
        default=1000,
        help="random object poses seen by the rig's cameras, per noise level",
    )
    p.add_argument(
        "--random-rigs",
        type=int,
        default=0,
        help="random stereo rigs (each around a random object), per noise level",
    )
    p.add_argument(
        "--model-noise-px",
        type=float,
        default=None,
        help="the uncertainty model's tap noise, px (default: the noise level studied)",
    )
    p.add_argument(
        "--max-rotation-bound-deg",
        type=float,
        default=EstimationConfig().max_rotation_bound_deg,
        help="the uncertainty rule's limit on an axis's 95 %% bound, deg",
    )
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
    p.add_argument(
        "--extra-taps",
        type=int,
        default=0,
        help="random cases: more taps per axis and view, evenly between T and X (Y), "
        "which only the refined rule uses",
    )
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")


def believed_cameras() -> Cameras:
    """The calibration the backend believes: ``[backend.cameras]`` where the rig's
    configuration gives it (a calibration's result, say), else the true ``[cameras]``."""
    return load_cameras(load_section("backend", BackendConfig))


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


def model_config(noise_px: float, args: argparse.Namespace) -> EstimationConfig:
    """The vote's limits with the uncertainty model's noise: the noise studied, unless
    told otherwise (noise-free taps keep the shipped model)."""
    sigma = args.model_noise_px or noise_px or EstimationConfig().tap_sigma_px
    return EstimationConfig(tap_sigma_px=sigma, max_rotation_bound_deg=args.max_rotation_bound_deg)


@dataclass
class Outcome:
    """One case under one method: refused, or its errors and whether the bounds held."""

    refused: bool
    position_mm: float = np.nan
    rotation_deg: float = np.nan
    covered_position: bool = False
    covered_axes: tuple[bool, bool, bool] = (False, False, False)


def outcomes(left: Camera, right: Camera, taps: Taps, pose: np.ndarray, model: EstimationConfig):
    """Each method's `Outcome` on the same taps. The plain estimate's uncertainty is
    computed once: the methods' estimates differ at most in their axes' signs, which leave
    it unchanged; the refined estimate carries its own."""
    estimates = {}
    for method, config in ((PAPER_RULE, replace(model, sign_rule="paper")), (VOTE, model)):
        with contextlib.suppress(DegenerateTaps):
            estimates[method] = estimate_pose(left, right, taps, config)
    if not estimates:
        return {method: Outcome(True) for method in METHODS}
    config = model if VOTE in estimates else replace(model, sign_rule="paper")
    uncertainty = pose_uncertainty(left, right, taps, config)
    judged = {method: uncertainty for method in estimates}
    if VOTE in estimates:
        if refusal(uncertainty, model) is None:
            estimates[CHECKED], judged[CHECKED] = estimates[VOTE], uncertainty
        with contextlib.suppress(DegenerateTaps):
            refined = checked_refined(left, right, taps, model, estimates[VOTE], uncertainty)
            estimates[REFINED], judged[REFINED] = refined, refined.uncertainty
    return {
        method: outcome(estimates[method], judged[method], pose)
        if method in estimates
        else Outcome(True)
        for method in METHODS
    }


def outcome(estimate, uncertainty, pose: np.ndarray) -> Outcome:
    """An accepted estimate's errors, and whether its uncertainty's 95 % bounds hold."""
    judged = bool(np.all(np.isfinite(uncertainty.jacobian)))
    inverse = np.linalg.pinv(uncertainty.position_cov_m2) if judged else np.zeros((3, 3))
    error_m = estimate.position - pose[:3, 3]
    axis_errors = axis_angles(estimate.rotation, pose[:3, :3])
    return Outcome(
        False,
        float(np.linalg.norm(error_m) * 1000),
        float(np.degrees(Rotation.from_matrix(pose[:3, :3].T @ estimate.rotation).magnitude())),
        judged and bool(error_m @ inverse @ error_m <= CHI2_3_95),
        tuple(
            judged and bool(e <= b)
            for e, b in zip(axis_errors, uncertainty.axis_95_rad, strict=True)
        ),
    )


def noisy(pixels: np.ndarray, noise_px: float, rng: np.random.Generator) -> Taps:
    """Taps from the exact pixels (2, 3 + 2k, 2: left/right, T/X/Y then k more on X and k
    on Y, u/v) plus Gaussian noise."""
    taps = (pixels + rng.normal(0.0, noise_px, pixels.shape)).tolist()
    extra = (len(taps[0]) - 3) // 2
    return Taps(
        *(ImageTaps(*(tuple(p) for p in side[:3])) for side in taps),
        *(
            AxisTaps(tuple(map(tuple, side[3 : 3 + extra])), tuple(map(tuple, side[3 + extra :])))
            for side in taps
        ),
    )


def tapped_points(pose: np.ndarray, extra: int = 0) -> np.ndarray:
    """T, X and Y (TAP_AXIS_LENGTH_M along the axes), then ``extra`` more points on X and
    as many on Y, evenly between T and X (Y)."""
    origin = pose[:3, 3]
    lengths = TAP_AXIS_LENGTH_M * np.arange(1, extra + 1) / (extra + 1)
    return np.array(
        [
            origin,
            *(origin + TAP_AXIS_LENGTH_M * pose[:3, i] for i in (0, 1)),
            *(origin + s * pose[:3, i] for i in (0, 1) for s in lengths),
        ]
    )


def visible_pixels(cameras: tuple[Camera, Camera], points: np.ndarray) -> np.ndarray | None:
    """The points' pixels in both cameras (OpenCV), or None unless all lie in both images."""
    images = []
    for camera in cameras:
        pixels = camera.project(points)
        if np.any(camera.depth(points) < MIN_DEPTH_M) or not all(map(camera.in_image, pixels)):
            return None
        images.append(pixels)
    return np.array(images)


def random_pose_case(true: tuple[Camera, Camera], rng: np.random.Generator, extra: int = 0):
    """A uniformly random orientation at a uniformly random point of the work area, drawn
    again until its taps lie in both images: (pose, exact pixels)."""
    for _ in range(DRAWS):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        pose[:3, 3] = rng.uniform(*WORK_AREA_M)
        pixels = visible_pixels(true, tapped_points(pose, extra))
        if pixels is not None:
            return pose, pixels
    raise RuntimeError("no random pose of the work area is seen by both cameras")


def random_camera(rng: np.random.Generator, position: np.ndarray, target: np.ndarray) -> Camera:
    """A 640x480 camera at ``position`` looking near ``target`` with a random roll, focal
    length 450-900 px and mild distortion."""
    z = (target - position) / np.linalg.norm(target - position)
    x = np.cross(rng.normal(size=3), z)
    x /= np.linalg.norm(x)
    f = rng.uniform(450.0, 900.0)
    K = np.array([[f, 0.0, 319.5 + rng.uniform(-10, 10)], [0.0, f, 239.5], [0.0, 0.0, 1.0]])
    dist = np.array([rng.uniform(-0.12, 0.02), rng.uniform(-0.01, 0.03), 0.0, 0.0, 0.0])
    return Camera.from_arrays(K, dist, np.column_stack([x, np.cross(z, x), z]), position, 640, 480)


def random_rig_case(rng: np.random.Generator, extra: int = 0):
    """A random object seen by two random cameras 0.8-2.5 m from it and 10-100 deg apart
    as seen from it: (cameras, pose, exact pixels)."""
    for _ in range(DRAWS):
        origin = rng.uniform(*WORK_AREA_M)
        first = rng.normal(size=3)
        first /= np.linalg.norm(first)
        turn = np.cross(first, rng.normal(size=3))
        angle = np.radians(rng.uniform(10.0, 100.0))
        second = Rotation.from_rotvec(angle * turn / np.linalg.norm(turn)).apply(first)
        cameras = tuple(
            random_camera(rng, origin + rng.uniform(0.8, 2.5) * u, origin + rng.normal(0, 0.1, 3))
            for u in (first, second)
        )
        pose = np.eye(4)
        pose[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        pose[:3, 3] = origin
        pixels = visible_pixels(cameras, tapped_points(pose, extra))
        if pixels is not None:
            return cameras, pose, pixels
    raise RuntimeError("no random rig sees its object")


def random_study(kind: str, count: int, noise_px: float, args, rng) -> dict:
    """Each method's figures over ``count`` random cases of one kind at one noise level."""
    model = model_config(noise_px, args)
    rows: dict[str, list[Outcome]] = {method: [] for method in METHODS}
    if kind == "rig":
        calibrations = load_section("cameras", Cameras)
        true = (Camera(calibrations.left), Camera(calibrations.right))
        position_mm, angle_deg = args.camera_position_error_mm, args.camera_angle_error_deg
        belief = believed_cameras()
        estimator = tuple(
            believed(c, position_mm, angle_deg, rng) for c in (belief.left, belief.right)
        )
    for _ in range(count):
        if kind == "rig":
            pose, pixels = random_pose_case(true, rng, args.extra_taps)
            cameras = estimator
        else:
            cameras, pose, pixels = random_rig_case(rng, args.extra_taps)
        taps = noisy(pixels, noise_px, rng)
        for method, outcome in outcomes(*cameras, taps, pose, model).items():
            rows[method].append(outcome)
    return {method: figures(outcomes_) for method, outcomes_ in rows.items()}


def figures(rows: list[Outcome]) -> dict:
    accepted = [r for r in rows if not r.refused]
    position = np.array([r.position_mm for r in accepted])
    rotation = np.array([r.rotation_deg for r in accepted])

    def percentile(values: np.ndarray, q: float) -> float | None:
        return round(float(np.percentile(values, q)), 2) if len(values) else None

    def share(flags: list[bool]) -> float | None:
        return round(100.0 * float(np.mean(flags)), 2) if flags else None

    return {
        "cases": len(rows),
        "refused_pct": share([r.refused for r in rows]),
        "position_mm_p50": percentile(position, 50),
        "position_mm_p95": percentile(position, 95),
        "rotation_deg_p50": percentile(rotation, 50),
        "rotation_deg_p95": percentile(rotation, 95),
        "over_45_deg": int(np.sum(rotation > WIDE_DEG)),
        "flipped": int(np.sum(rotation > FLIP_DEG)),
        "covered_position_pct": share([r.covered_position for r in accepted]),
        "covered_axes_pct": [share([r.covered_axes[i] for r in accepted]) for i in range(3)],
    }


def table1(args: argparse.Namespace, noise_px: float, rng: np.random.Generator) -> dict:
    """The Table 1 protocol at one noise level: {method: {point: errors, refused}}."""
    cameras = load_section("cameras", Cameras)
    position_mm, angle_deg = args.camera_position_error_mm, args.camera_angle_error_deg
    belief = believed_cameras()
    left = believed(belief.left, position_mm, angle_deg, rng)
    right = believed(belief.right, position_mm, angle_deg, rng)
    model = model_config(noise_px, args)
    configs = {
        PAPER_RULE: replace(model, sign_rule="paper"),
        VOTE: model,
        CHECKED: model,
        REFINED: model,
    }
    results: dict = {}
    for name, pose in OBJECTS.items():
        samples = [ideal_taps(cameras, pose, noise_px, rng) for _ in range(args.estimates)]
        for method, config in configs.items():
            rows, refused = [], 0
            for raw in samples:  # the same taps for every method
                taps = as_taps(raw)
                try:
                    estimate = estimate_pose(left, right, taps, config)
                    if method == CHECKED:
                        problem = refusal(pose_uncertainty(left, right, taps, config), config)
                        if problem is not None:
                            raise problem
                    if method == REFINED:
                        estimate = checked_refined(left, right, taps, config, initial=estimate)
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


def run_study(args: argparse.Namespace) -> dict:
    """{"table1": {noise: ...}, "random_poses": {noise: ...}, "random_rigs": {noise: ...}},
    the noise levels as strings (JSON keys); a section with no cases is left out."""
    results: dict = {"table1": {}}
    for index, noise in enumerate(args.noise_px):
        key = f"{noise:g}"
        results["table1"][key] = table1(args, noise, np.random.default_rng([args.seed, index]))
        for section, kind, count in (
            ("random_poses", "rig", args.random_poses),
            ("random_rigs", "random", args.random_rigs),
        ):
            if count > 0:
                rng = np.random.default_rng([args.seed, index, len(section)])
                results.setdefault(section, {})[key] = random_study(kind, count, noise, args, rng)
    return results


def print_table1(results: dict, args: argparse.Namespace, noise: str) -> None:
    print(
        f"Estimation study: {len(OBJECTS)} points x {args.estimates} estimates, tap noise "
        f"{noise} px, calibration error {args.camera_position_error_mm} mm / "
        f"{args.camera_angle_error_deg} deg (avg-abs / max-abs)"
    )
    header = "method                point  " + "  ".join(f"{a:>13s}" for a in AXES) + "  refused"
    print(header)
    for method, points in results.items():
        for point, row in points.items():
            cells = "  ".join(f"{row['avg_abs'][a]:6.1f}/{row['max_abs'][a]:6.1f}" for a in AXES)
            print(f"{method:21s} {point:5s}  {cells}  {row['refused']:7d}")


def print_random(title: str, results: dict) -> None:
    print(f"\n{title}")
    print(
        "noise  method                 refused   position mm     rotation deg   >45deg  flipped"
        "   95 % bound holds, %"
    )
    print(
        "px                                      p50     p95      p50     p95                "
        "    pos     X     Y     Z"
    )

    def cell(value, width: int, digits: int = 1) -> str:
        return f"{'-':>{width}s}" if value is None else f"{value:{width}.{digits}f}"

    for noise, methods in results.items():
        for method, f in methods.items():
            axes = "".join(cell(v, 6) for v in f["covered_axes_pct"])
            print(
                f"{noise:5s}  {method:21s} {cell(f['refused_pct'], 6, 2)} %"
                f"{cell(f['position_mm_p50'], 8)}{cell(f['position_mm_p95'], 8)}"
                f"{cell(f['rotation_deg_p50'], 9, 2)}{cell(f['rotation_deg_p95'], 8, 2)}"
                f"{f['over_45_deg']:8d}{f['flipped']:9d}  {cell(f['covered_position_pct'], 6)}"
                f"{axes}"
            )
            noise = ""


def extra_note(args: argparse.Namespace) -> str:
    if not args.extra_taps:
        return ""
    return f"; {args.extra_taps} more taps per axis and view, used by the refined rule only"


def print_study(results: dict, args: argparse.Namespace) -> None:
    for noise, table in results["table1"].items():
        print_table1(table, args, noise)
        print()
    print("Paper, Table 1 (ranges over its three points; avg-abs and max-abs):")
    for what, (avg, worst) in PAPER.items():
        print(f"  {what:26s} avg {avg:28s} max {worst}")
    model = "the noise level" if args.model_noise_px is None else f"{args.model_noise_px:g} px"
    if "random_poses" in results:
        print_random(
            f"Random poses: {args.random_poses} per noise level, uniformly random orientations "
            "at random points of the work area with all taps in both of the rig's images; "
            f"X and Y tapped {TAP_AXIS_LENGTH_M * 1000:.0f} mm from T; the uncertainty "
            f"model's noise: {model}{extra_note(args)}",
            results["random_poses"],
        )
    if "random_rigs" in results:
        print_random(
            f"Random rigs: {args.random_rigs} per noise level, two random 640x480 cameras "
            "0.8-2.5 m from a random object, 10-100 deg apart, with all taps in both images"
            + extra_note(args),
            results["random_rigs"],
        )


def run(args: argparse.Namespace) -> int:
    results = run_study(args)
    if args.json:
        print(json.dumps(results))
    else:
        print_study(results, args)
    sys.stdout.flush()
    return 0
