"""`validate_scene`: a scene must be physically possible, grippable and in both cameras' view.

The checks, each failing with a ValueError that names the objects and the numbers:

1. the jaw can close on the handle and the tool's jaws on the cable (sizes);
2. nothing below the seabed (the cable's axis at least its radius above it);
3. no two objects inside each other: their axis-aligned bounding boxes (AABBs) may touch
   but not overlap by more than `OVERLAP_TOLERANCE_M` on every axis. The AABBs are those
   of the solids' corner points, so tilted solids are checked conservatively. The tool
   standing in the bucket is the one allowed overlap: then all its corner points must be
   inside the cavity or above the rim;
4. with cameras: every key point of the bucket (its 8 outer corners), the tool's handle
   (ends and centre) and the cable (its points and segment midpoints) in front of both
   cameras and inside both images, projected with OpenCV and the lens distortion.
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING

import cv2
import numpy as np

from protocol.cameras import CameraCalibration, Cameras
from protocol.site import bucket_pose
from protocol.urdf import load_robot

from . import geometry as geo

if TYPE_CHECKING:
    from .config import SceneConfig

OVERLAP_TOLERANCE_M = 0.001  # touching solids (a box on a box) are fine
SEABED_TOLERANCE_M = 1e-4
MIN_DEPTH_M = 0.05  # a point nearer than this in front of the lens counts as behind it
MAX_FIELD_RADIUS = 10.0  # normalised image radius searched for the lens model's fold


def validate_scene(scene: SceneConfig, cameras: Cameras | None = None) -> None:
    """Raise ValueError with the reason if ``scene`` is not valid (with ``cameras``, also
    if a key point is out of view); return None if it is."""
    _check_sizes(scene)
    solids = _solids(scene)
    _check_seabed(scene, solids)
    in_bucket = _tool_in_bucket(scene, solids["tool"])
    names = list(solids)
    for a, b in itertools.combinations(names, 2):
        if a.startswith("cable") and b.startswith("cable"):
            continue
        if {a, b} == {"tool", "bucket"} and in_bucket:
            continue
        _check_overlap(a, solids[a], b, solids[b])
    if cameras is not None:
        for side, camera in (("left", cameras.left), ("right", cameras.right)):
            for label, point in key_points(scene):
                _check_in_view(label, point, side, camera)


def key_points(scene: SceneConfig) -> list[tuple[str, np.ndarray]]:
    """(label, base-frame point m) of what both cameras must see."""
    bucket = scene.bucket
    hx, hy = (s / 2 + bucket.wall_thickness_m for s in bucket.inner_size_m[:2])
    local = [
        [sx * hx, sy * hy, z]
        for sx in (-1, 1)
        for sy in (-1, 1)
        for z in (-bucket.wall_thickness_m, bucket.inner_size_m[2])
    ]
    corners = geo.transform_points(bucket_pose(bucket), local)
    points = [(f"bucket corner {k}", p) for k, p in enumerate(corners)]
    centre, axis = geo.handle_axis(scene.tool, geo.initial_tool_pose(scene))
    half = scene.tool.handle.length_m / 2
    points += [("tool handle end a", centre + half * axis), ("tool handle centre", centre)]
    points.append(("tool handle end b", centre - half * axis))
    cable = np.asarray(scene.cable.points_m, float)
    points += [(f"cable point {k}", p) for k, p in enumerate(cable)]
    middles = (cable[1:] + cable[:-1]) / 2
    points += [(f"cable segment {k} midpoint", p) for k, p in enumerate(middles)]
    return points


def _check_sizes(scene: SceneConfig) -> None:
    diameter_mm = 2000 * scene.tool.handle.radius_m
    jaw_max_mm = 2000 * load_robot().joint("jaw").upper
    if diameter_mm >= jaw_max_mm:
        raise ValueError(
            f"the tool handle ({diameter_mm:.0f} mm across) does not fit the jaw, which "
            f"opens to {jaw_max_mm:.0f} mm"
        )
    jaws, cable_mm = scene.tool.jaws, 2000 * scene.cable.radius_m
    if not jaws.closed_gap_mm < cable_mm < jaws.open_gap_mm:
        raise ValueError(
            f"the tool's jaws (gap {jaws.closed_gap_mm:g} .. {jaws.open_gap_mm:g} mm) cannot "
            f"grip the cable ({cable_mm:g} mm across)"
        )


def _solids(scene: SceneConfig) -> dict[str, np.ndarray]:
    """Corner points (n, 3) of every object by its name in messages."""
    solids = {f"ROV box {p.name!r}": p.corners() for p in geo.rov_parts(scene)}
    solids["bucket"] = np.vstack([p.corners() for p in geo.bucket_parts(scene.bucket)])
    tool = geo.tool_parts(scene.tool, geo.initial_tool_pose(scene), opening=1.0)
    solids["tool"] = np.vstack([p.corners() for p in tool])
    points, r = np.asarray(scene.cable.points_m, float), scene.cable.radius_m
    for k, (p0, p1) in enumerate(itertools.pairwise(points)):
        solids[f"cable segment {k}"] = np.vstack([p0 - r, p0 + r, p1 - r, p1 + r])
    return solids


def _check_seabed(scene: SceneConfig, solids: dict[str, np.ndarray]) -> None:
    seabed = scene.seabed_z_m
    for k, p in enumerate(scene.cable.points_m):
        if p[2] - scene.cable.radius_m < seabed - SEABED_TOLERANCE_M:
            raise ValueError(
                f"cable point {k} at z = {p[2]:.3f} m is below the seabed: its axis must be "
                f"at least its radius {scene.cable.radius_m:g} m above z = {seabed:g} m"
            )
    for name, corners in solids.items():
        low = float(corners[:, 2].min())
        if not name.startswith("cable") and low < seabed - SEABED_TOLERANCE_M:
            raise ValueError(
                f"{name} reaches down to z = {low:.3f} m, below the seabed at z = {seabed:g} m"
            )


def _tool_in_bucket(scene: SceneConfig, tool_corners: np.ndarray) -> bool:
    """Whether the tool stands in the bucket; raises if it is partly through its walls."""
    bucket = scene.bucket
    local = geo.transform_points(np.linalg.inv(bucket_pose(bucket)), tool_corners)
    hx, hy, depth = bucket.inner_size_m[0] / 2, bucket.inner_size_m[1] / 2, bucket.inner_size_m[2]
    tol = OVERLAP_TOLERANCE_M
    across = (np.abs(local[:, 0]) <= hx + tol) & (np.abs(local[:, 1]) <= hy + tol)
    inside = across & (local[:, 2] >= -tol) & (local[:, 2] <= depth)
    if not inside.any():
        return False
    fine = (across & (local[:, 2] >= -tol)) | (local[:, 2] >= depth - tol)
    if not fine.all():
        bad = local[~fine][0]
        raise ValueError(
            f"the tool goes through the bucket's walls or floor: {int((~fine).sum())} of its "
            f"corner points lie outside the cavity, e.g. ({bad[0]:.3f}, {bad[1]:.3f}, "
            f"{bad[2]:.3f}) m in the bucket frame (cavity |x| <= {hx:g}, |y| <= {hy:g}, "
            f"0 <= z <= {depth:g} m)"
        )
    return True


def _check_overlap(a: str, corners_a: np.ndarray, b: str, corners_b: np.ndarray) -> None:
    lo_a, hi_a = geo.aabb(corners_a)
    lo_b, hi_b = geo.aabb(corners_b)
    shared = np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b)
    if np.all(shared > OVERLAP_TOLERANCE_M):
        box = " x ".join(f"{1000 * s:.0f}" for s in shared)
        raise ValueError(
            f"{a} and {b} are inside each other: their bounding boxes overlap by {box} mm "
            f"(x, y, z); {a} spans {_span(lo_a, hi_a)}, {b} spans {_span(lo_b, hi_b)}"
        )


def _span(lo: np.ndarray, hi: np.ndarray) -> str:
    return ", ".join(f"{c} {lo[i]:.3f} .. {hi[i]:.3f}" for i, c in enumerate("xyz")) + " m"


def _check_in_view(label: str, point: np.ndarray, side: str, camera: CameraCalibration) -> None:
    R_cam_base = camera.R_base_camera().T
    tvec = -R_cam_base @ camera.t_base_camera()
    in_camera = R_cam_base @ point + tvec
    where = f"{label} at ({point[0]:.3f}, {point[1]:.3f}, {point[2]:.3f}) m"
    if in_camera[2] < MIN_DEPTH_M:
        raise ValueError(f"{where} is behind the {side} camera (depth {in_camera[2]:.3f} m)")
    radius = float(np.hypot(in_camera[0], in_camera[1]) / in_camera[2])
    pixel, _ = cv2.projectPoints(
        point.reshape(1, 1, 3), cv2.Rodrigues(R_cam_base)[0], tvec, camera.K(), camera.dist()
    )
    u, v = pixel.reshape(2)
    inside = -0.5 <= u <= camera.width - 0.5 and -0.5 <= v <= camera.height - 0.5
    if radius > _fold_radius(camera.dist()) or not inside:
        raise ValueError(
            f"{where} is outside the {side} camera's image: it projects to ({u:.0f}, {v:.0f}) "
            f"px, the image is {camera.width} x {camera.height} px"
        )


def _fold_radius(dist: np.ndarray) -> float:
    """Normalised radius where the radial distortion stops growing (points beyond it would
    wrongly project back into the image); MAX_FIELD_RADIUS if it never does."""
    k1, k2, _, _, k3 = dist
    r = np.linspace(0.0, MAX_FIELD_RADIUS, 10001)
    growth = 1 + 3 * k1 * r**2 + 5 * k2 * r**4 + 7 * k3 * r**6
    folded = np.nonzero(growth <= 0.0)[0]
    return float(r[folded[0]]) if folded.size else MAX_FIELD_RADIUS
