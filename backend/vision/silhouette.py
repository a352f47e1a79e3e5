"""A cylinder's axis from its two silhouette lines in each of two views.

A cylinder (the tool's handle, the cable) shows as two nearly parallel silhouette lines.
The planes through the camera's centre and those lines are tangent to the cylinder and
symmetric about the plane through the centre and the axis (the reflection in that plane
maps the cylinder and the centre to themselves), so their bisecting plane contains the
axis: exactly for a round cylinder, whatever the perspective. The two views' axis planes
then meet in the axis itself. An axis found so rests on every pixel of four edges, a
tapped axis on two taps.

In each view, from a tap near the cylinder: the nearest strong edge line (`snap`) is one
silhouette line; the other is the nearest edge parallel to it, on the tap's side (either
side when the tap is on the edge), of the opposite colour step: the cylinder is brighter
than what lies on both its sides, or darker (the mean profile across the first line, over
its length, shows where). Both are then followed past their ends as long as the edge goes
on (LSD often finds a silhouette line in pieces). The planes are fitted to the edge points
undistorted, as two lines of one direction (the shorter edge borrows the longer's).

Conditioning: the axis's direction is as good as the two axis planes are apart
(``plane_angle_deg``); an axis lying almost in the plane through both cameras and the
object (e.g. along the stereo baseline) is poorly fixed, as it is for taps (`touch`). The
default scene's handle, resting in its bucket, is such an axis: its planes meet at 8 deg,
and on the rendered frames each view's plane comes out up to 2.5 deg off the truth, the axis
5-20 deg (tests/backend/vision/test_silhouette.py). From exact silhouette lines the axis
is exact (to 1e-9).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .snap import (
    DEFAULT_RADIUS_PX,
    PROFILE_STEP_PX,
    SEARCH_MARGIN_PX,
    EdgeLine,
    _edges_near,
    _Window,
    refine_edge,
)

MAX_WIDTH_PX = 40.0  # the silhouette lines at most this far apart...
MIN_WIDTH_PX = 2.0  # ...and at least this
MAX_ANGLE_DEG = 8.0  # and at most this far from parallel
PARTNER_STRENGTH = 0.3  # the far edge's mean derivative peak, at least this part of the near's
ON_EDGE_PX = 1.5  # a tap this close to the near edge may have the cylinder on either side
GROW_STEP_PX = 6.0  # a silhouette line is followed past its ends this far at a time...
GROW_TOL_PX = 0.75  # ...while the edge stays this close to the line so far
MAX_GROW_STEPS = 40


@dataclass(frozen=True)
class Silhouette:
    """A cylinder's two silhouette lines in one view and the plane they give.

    ``edges``: the near and the far line (px); ``width_px``: their distance at the middle;
    ``plane``: the unit normal (base frame) of the plane through the camera's centre that
    bisects the lines' planes and contains the axis; ``edge_planes``: those two planes'
    normals, each pointing into the cylinder's side; ``axis_image``: the axis plane's line
    in the image over the lines' extent, two points (distorted px); ``camera``: the view.
    """

    edges: tuple[EdgeLine, EdgeLine]
    width_px: float
    plane: np.ndarray
    edge_planes: tuple[np.ndarray, np.ndarray]
    axis_image: tuple[tuple[float, float], tuple[float, float]]
    camera: Camera


@dataclass(frozen=True)
class CylinderAxis:
    """The axis of a cylinder from its silhouettes in two views.

    ``direction``: unit, base frame (its sign is not fixed by the image: an axis);
    ``point``: a point on it, m (the middle of the two views' tapped parts);
    ``plane_angle_deg``: the angle the two axis planes meet at, the conditioning;
    ``views``: the two `Silhouette`."""

    direction: np.ndarray
    point: np.ndarray
    plane_angle_deg: float
    views: tuple[Silhouette, Silhouette]


def silhouette(
    image: np.ndarray,
    camera: Camera,
    pixel: tuple[float, float],
    radius_px: float = DEFAULT_RADIUS_PX,
    max_width_px: float = MAX_WIDTH_PX,
) -> Silhouette | None:
    """The silhouette of the cylinder near ``pixel`` in ``image`` (BGR or grey, uint8), or
    None when no strong edge is within ``radius_px`` or it has no partner."""
    window = _Window(image, pixel, radius_px + max_width_px + SEARCH_MARGIN_PX)
    for near in _edges_near(window, pixel, radius_px, wanted=3)[:3]:
        far = _partner(window, near, pixel, max_width_px)
        if far is None:
            continue
        near, far = _over_common_extent(window, near, far)
        return _silhouette(camera, near, far)
    return None


def cylinder_axis(left: Silhouette | None, right: Silhouette | None) -> CylinderAxis | None:
    """The axis from the two views' silhouettes (None when either is missing)."""
    if left is None or right is None:
        return None
    m1, m2 = left.plane, right.plane
    line = np.cross(m1, m2)
    angle = math.degrees(math.atan2(np.linalg.norm(line), abs(float(m1 @ m2))))
    if np.linalg.norm(line) < 1e-12:
        return None
    direction = line / np.linalg.norm(line)
    # The axis: the points on both planes. The point: the middle of the points of the axis
    # nearest each view's ray through the middle of its silhouette.
    c1, c2 = left.camera.centre, right.camera.centre
    normals = np.array([m1, m2])
    offsets = np.array([m1 @ c1, m2 @ c2])
    base = normals.T @ np.linalg.solve(normals @ normals.T, offsets)  # least-norm point
    nearest = [
        _nearest_on_line(base, direction, view.camera.centre, _middle_ray(view))
        for view in (left, right)
    ]
    return CylinderAxis(direction, (nearest[0] + nearest[1]) / 2, angle, (left, right))


def _partner(
    window: _Window, near: EdgeLine, pixel: tuple[float, float], max_width_px: float
) -> EdgeLine | None:
    """The cylinder's other silhouette line: the nearest parallel edge of the opposite
    colour step on the tap's side of ``near`` (either side when the tap is on it)."""
    side = near.signed_distance(pixel)
    sides = (1.0, -1.0) if abs(side) <= ON_EDGE_PX else (math.copysign(1.0, side),)
    start, end = np.array(near.start), np.array(near.end)
    t, n = near.direction, near.normal
    weights = -np.asarray(near.weights)  # the far edge steps back: brighter towards -n
    # the mean profile across the near edge, its far side
    along = np.arange(0.5, near.length_px, 1.0)
    offsets = np.arange(-max_width_px - 2.0, max_width_px + 2.0 + 1e-9, PROFILE_STEP_PX)
    grid = start + along[:, None, None] * t + offsets[None, :, None] * n
    colours, inside = window.sample(grid)
    if inside.sum() == 0:
        return None
    profile = np.median(colours @ weights, axis=0)
    derivative = np.gradient(profile, PROFILE_STEP_PX)
    near_peak = float(-derivative[np.abs(offsets) <= 1.0].min())  # the near edge itself
    found = []
    for sign in sides:
        beyond = (sign * offsets >= MIN_WIDTH_PX) & (sign * offsets <= max_width_px)
        candidates = np.flatnonzero(beyond & _local_maxima(derivative))
        strong = [i for i in candidates if derivative[i] >= PARTNER_STRENGTH * near_peak]
        if strong:
            found.append(min(strong, key=lambda i: abs(offsets[i])))
    for i in sorted(found, key=lambda i: abs(offsets[i])):
        shift = offsets[i] * n
        far = refine_edge(window, start + shift, end + shift, weights, half_px=2.0)
        if far is None:
            continue
        cos = abs(float(far.direction @ t))
        if math.degrees(math.acos(min(1.0, cos))) <= MAX_ANGLE_DEG:
            return far
    return None


def _local_maxima(values: np.ndarray) -> np.ndarray:
    peak = np.zeros(len(values), bool)
    peak[1:-1] = (values[1:-1] >= values[:-2]) & (values[1:-1] > values[2:])
    return peak


def _over_common_extent(
    window: _Window, near: EdgeLine, far: EdgeLine
) -> tuple[EdgeLine, EdgeLine]:
    """Both lines followed as far as they go (`_grown`): LSD often finds a silhouette line
    in pieces (a snow flake on it, a weak stretch), and the longer a line the better its
    direction."""
    return _grown(window, near), _grown(window, far)


def _grown(window: _Window, edge: EdgeLine) -> EdgeLine:
    """``edge`` followed past both its ends, `GROW_STEP_PX` at a time, while each step's
    profiles all show the same edge (its colour step at least `MIN_CONTRAST`) within
    `GROW_TOL_PX` of the line so far; refitted to all the points."""
    weights = np.asarray(edge.weights)
    points = edge.points
    for sign in (1.0, -1.0):
        for _ in range(MAX_GROW_STEPS):
            line = _fitted(edge, points, weights)
            t = line.direction
            tip = np.array(line.end if sign > 0 else line.start)
            a, b = (tip, tip + GROW_STEP_PX * t) if sign > 0 else (tip - GROW_STEP_PX * t, tip)
            step = refine_edge(window, a, b, weights, half_px=1.5)
            if step is None or len(step.points) < GROW_STEP_PX - 1:
                break
            off = np.abs((step.points - line.start) @ line.normal)
            if off.max() > GROW_TOL_PX:
                break
            points = np.vstack([points, step.points])
    return _fitted(edge, points, weights)


def _fitted(edge: EdgeLine, points: np.ndarray, weights: np.ndarray) -> EdgeLine:
    """An `EdgeLine` through ``points`` (total least squares), oriented as ``edge``."""
    centre = points.mean(axis=0)
    direction = np.linalg.svd(points - centre, full_matrices=False)[2][0]
    if direction @ edge.direction < 0:
        direction = -direction
    s = (points - centre) @ direction
    a, b = centre + s.min() * direction, centre + s.max() * direction
    normal = np.array([-direction[1], direction[0]])
    rms = float(np.sqrt(np.mean(((points - centre) @ normal) ** 2)))
    return EdgeLine(
        (float(a[0]), float(a[1])),
        (float(b[0]), float(b[1])),
        points,
        edge.contrast,
        tuple(float(w) for w in weights),
        rms,
    )


def _edge_planes(camera: Camera, near: EdgeLine, far: EdgeLine) -> list[np.ndarray]:
    """The unit normals (base frame) of the planes through the camera's centre and the two
    lines, fitted to the undistorted edge points as two parallel lines (one direction from
    both edges' points about their own centres: the shorter edge, often cut by a snow flake
    or a neighbour, borrows the longer's direction; the silhouettes of a thin cylinder
    converge by a fraction of a degree, and their mean direction is the axis image's)."""
    points = [camera.undistort(edge.points) for edge in (near, far)]
    centres = [p.mean(axis=0) for p in points]
    pooled = np.vstack([p - c for p, c in zip(points, centres, strict=True)])
    dx, dy = np.linalg.svd(pooled, full_matrices=False)[2][0]
    normals = []
    for cx, cy in centres:
        normal = camera.R @ np.cross([cx, cy, 1.0], [dx, dy, 0.0])  # camera -> base frame
        normals.append(normal / np.linalg.norm(normal))
    return normals


def _silhouette(camera: Camera, near: EdgeLine, far: EdgeLine) -> Silhouette:
    mid_near = (np.array(near.start) + near.end) / 2
    mid_far_foot, width = far.nearest(tuple(mid_near))
    inside = (mid_near + np.array(mid_far_foot)) / 2
    inward = camera.rays(inside.reshape(1, 2))[0]
    planes = [n if n @ inward > 0 else -n for n in _edge_planes(camera, near, far)]
    plane = planes[0] - planes[1]
    plane /= np.linalg.norm(plane)
    return Silhouette(
        (near, far),
        width,
        plane,
        (planes[0], planes[1]),
        _axis_image(camera, plane, near, far),
        camera,
    )


def _axis_image(
    camera: Camera, plane: np.ndarray, near: EdgeLine, far: EdgeLine
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The axis plane's image line over the silhouette's extent, distorted px."""
    line = camera.R.T @ plane  # camera frame: l . [x, y, 1] = 0 on the z = 1 plane
    ends = []
    for end in (near.start, near.end):
        foot = np.array(far.nearest(end)[0])
        x, y = camera.undistort(((np.array(end) + foot) / 2).reshape(1, 2))[0]
        k = (line @ [x, y, 1.0]) / (line[0] ** 2 + line[1] ** 2)
        ends.append([x - k * line[0], y - k * line[1], 1.0])
    pixels, _ = cv2.projectPoints(
        np.array(ends).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.dist
    )
    (u0, v0), (u1, v1) = pixels.reshape(2, 2)
    return (float(u0), float(v0)), (float(u1), float(v1))


def _middle_ray(view: Silhouette) -> np.ndarray:
    u, v = np.mean(view.axis_image, axis=0)
    return view.camera.rays(np.array([[u, v]]))[0]


def _nearest_on_line(
    point: np.ndarray, direction: np.ndarray, origin: np.ndarray, ray: np.ndarray
) -> np.ndarray:
    """The point of the line (``point``, ``direction``) nearest the ray (``origin``, ``ray``)."""
    w = point - origin
    b = float(direction @ ray)
    denominator = 1.0 - b * b
    if denominator < 1e-12:
        return point
    s = (b * float(ray @ w) - float(direction @ w)) / denominator
    return point + s * direction
