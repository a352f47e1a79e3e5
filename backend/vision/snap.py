"""Snapping a tap to the image: the nearest strong edge line or corner within a small radius.

In the loupe a tap may snap to a strong structure near it: an edge line of the handle or
the cable, or a corner. An edge is found in two stages:

1. detection: OpenCV's line segment detector (LSD) on each colour channel of a window
   around the tap (an edge between two colours of about equal brightness is lost in grey).
   LSD's own threshold is a-contrario (a segment is kept when fewer than one as aligned
   would arise by chance in the window's noise), so the sensor noise and the marine snow
   give few segments; segments shorter than `MIN_SEGMENT_PX` are dropped (a snow flake's
   outline);
2. refinement (`refine_edge`): across the segment, every pixel along it, the profile of the
   lightly smoothed image (`SMOOTH_SIGMA_PX`) is sampled at 1/4 px, in grey where the
   edge's grey step is strong enough, else in the colour step across it; the edge is where
   the profile's derivative peaks (a parabola through the peak and its neighbours), and a
   line is fitted to those points by total least squares, twice dropping points far from
   it (a snow flake on the edge, where the edge leaves the object).

An edge is strong when its contrast, the step across it 2-4 px either side, is at least
`MIN_CONTRAST` grey levels: about five times the emulated sensor's noise (2.5), below the
handle's step against the bucket (14-26 on the default scene's frames) and far below the
cable's against the seabed. The snapped point is the foot of the perpendicular from the tap
on the refined line (within its extent, lengthened by `EXTEND_PX`). On the rendered frames
of the default scene the snapped points lie within 1.2 px of the handle's true silhouette
lines (half within 0.2 px on the NumPy renderer's, 0.6 px on GL's;
tests/backend/vision/test_snap.py); a snap takes about 7 ms.

A corner (`snap_corner`) is a `cv2.goodFeaturesToTrack` point refined by
`cv2.cornerSubPix`, kept when the structure tensor's smaller eigenvalue there is at least
`MIN_CORNER_EIGEN` (the water's 99.9th percentile on the default frames is 0.019) and the
ring around it is not uniform (at least `MIN_CONTRAST` between its darkest and brightest
point): a snow flake, a bright blob on a uniform ring, scores as high an eigenvalue as a
corner (0.04) and is no corner.

A cylinder's axis from its two silhouette lines: `silhouette`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

DEFAULT_RADIUS_PX = 12.0  # a tap snaps to structure at most this far from it, px

MIN_SEGMENT_PX = 8.0  # shorter LSD segments are dropped: snow flakes, noise
MIN_CONTRAST = 12.0  # grey levels across an edge, at least (~5x the sensor noise)
SMOOTH_SIGMA_PX = 1.0  # Gaussian smoothing before the profiles (noise, JPEG blocks)
PROFILE_HALF_PX = 4.0  # an edge is looked for this far either side of its first guess
PROFILE_STEP_PX = 0.25
CONTRAST_NEAR_PX, CONTRAST_FAR_PX = 2.0, 4.0  # the sides' grey levels, averaged there
OUTLIER_PX = 0.5  # edge points farther from the fitted line, and 3 MADs, are dropped
MIN_EDGE_POINTS = 6
SEARCH_MARGIN_PX = 24.0  # the detection window reaches this far past the radius
MAX_CANDIDATES = 6  # segments refined per snap, nearest first, at most
LSD_SLACK_PX = 2.0  # LSD's segments lie within this of the refined edge
EXTEND_PX = 6.0  # an edge continues this far past its last edge point (a snow flake's gap)

MIN_CORNER_EIGEN = 0.015  # cv2.cornerMinEigenVal (block 5, Sobel 3) of a corner, at least
CORNER_RING_PX = 4.0  # the ring a corner must not be uniform on


Kind = Literal["edge", "corner"]


@dataclass(frozen=True)
class EdgeLine:
    """A refined edge line in the (distorted) image, px.

    ``start``, ``end``: the line's extent over its edge points; ``points``: the edge points
    (N, 2) px it was fitted to; ``weights``: the channels' weights of the profiles it was
    found in (`refine_edge`), signed so that the weighted image is brighter on the side of
    the normal (-dy, dx) of ``start`` -> ``end``; ``contrast``: the step of the weighted
    image across the edge (grey levels, positive); ``rms_px``: the points' RMS distance
    from the line.
    """

    start: tuple[float, float]
    end: tuple[float, float]
    points: np.ndarray
    contrast: float
    weights: tuple[float, ...]
    rms_px: float

    @property
    def direction(self) -> np.ndarray:
        d = np.subtract(self.end, self.start)
        return d / np.linalg.norm(d)

    @property
    def normal(self) -> np.ndarray:
        dx, dy = self.direction
        return np.array([-dy, dx])

    @property
    def length_px(self) -> float:
        return float(np.hypot(*np.subtract(self.end, self.start)))

    def nearest(self, pixel: tuple[float, float]) -> tuple[tuple[float, float], float]:
        """The point of the line nearest ``pixel`` (the foot of the perpendicular, clamped to
        the extent lengthened by `EXTEND_PX` at both ends) and its distance, px."""
        p, a = np.asarray(pixel, float), np.asarray(self.start, float)
        s = float(np.clip((p - a) @ self.direction, -EXTEND_PX, self.length_px + EXTEND_PX))
        foot = a + s * self.direction
        return (float(foot[0]), float(foot[1])), float(np.hypot(*(p - foot)))

    def signed_distance(self, pixel: tuple[float, float]) -> float:
        """Distance of ``pixel`` from the (infinite) line, positive on the normal's side."""
        return float((np.asarray(pixel, float) - self.start) @ self.normal)


@dataclass(frozen=True)
class Snap:
    """Where a tap snaps to: ``point`` px; the edge's ``line`` (two end points, px; None for
    a corner); ``strength``: an edge's contrast, a corner's ring range (grey levels);
    ``distance_px`` from the tap."""

    kind: Kind
    point: tuple[float, float]
    line: tuple[tuple[float, float], tuple[float, float]] | None
    strength: float
    distance_px: float


class _Window:
    """A square of the image around a tap: its grey levels (uint8, for the corners), its
    channels (uint8, for LSD) and their smoothed float copy (for the profiles); ``origin``
    is its top-left pixel."""

    def __init__(self, image: np.ndarray, pixel: tuple[float, float], half_px: float) -> None:
        h, w = image.shape[:2]
        half = math.ceil(half_px)
        u, v = round(pixel[0]), round(pixel[1])
        x0, y0 = max(0, u - half), max(0, v - half)
        x1, y1 = min(w, max(x0, u + half + 1)), min(h, max(y0, v + half + 1))
        self.origin = np.array([x0, y0], float)
        crop = np.ascontiguousarray(image[y0:y1, x0:x1])
        if crop.ndim == 2:
            crop = crop[:, :, None]
        self.channels = [np.ascontiguousarray(crop[:, :, k]) for k in range(crop.shape[2])]
        colour = crop.shape[2] == 3 and crop.size > 0
        self.gray = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY) if colour else self.channels[0]
        if crop.size == 0:  # the tap far outside the image
            self.smooth = crop.astype(np.float32)
            return
        smooth = cv2.GaussianBlur(crop.astype(np.float32), (0, 0), SMOOTH_SIGMA_PX)
        self.smooth = smooth.reshape(crop.shape)

    @property
    def empty(self) -> bool:
        return min(self.gray.shape[:2]) < 3

    def sample(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smoothed colours (..., C) at image points (..., 2) px, bilinear, and which lie
        inside the window."""
        local = (points - self.origin).astype(np.float32)
        h, w = self.smooth.shape[:2]
        inside = (
            (local[..., 0] >= 0)
            & (local[..., 0] <= w - 1)
            & (local[..., 1] >= 0)
            & (local[..., 1] <= h - 1)
        )
        flat = local.reshape(-1, 1, 2)
        values = cv2.remap(
            self.smooth,
            flat[..., 0],
            flat[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        return values.reshape(*points.shape[:-1], self.smooth.shape[2]), inside


def _segments(window: _Window) -> np.ndarray:
    """LSD's segments (N, 4) as x0, y0, x1, y1 image px, those of `MIN_SEGMENT_PX` or more."""
    if window.empty:
        return np.empty((0, 4))
    detector = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    found = [detector.detect(channel)[0] for channel in window.channels]
    found = [f.reshape(-1, 4) for f in found if f is not None]
    if not found:
        return np.empty((0, 4))
    segments = np.vstack(found).astype(float) + np.tile(window.origin, 2)
    lengths = np.hypot(segments[:, 2] - segments[:, 0], segments[:, 3] - segments[:, 1])
    return segments[lengths >= MIN_SEGMENT_PX]


def _segment_distance(pixel: tuple[float, float], segment: np.ndarray) -> float:
    a, b, p = segment[:2], segment[2:], np.asarray(pixel, float)
    d = b - a
    s = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
    return float(np.hypot(*(p - a - s * d)))


def refine_edge(
    window: _Window,
    start: np.ndarray,
    end: np.ndarray,
    weights: np.ndarray | None = None,
    half_px: float = PROFILE_HALF_PX,
) -> EdgeLine | None:
    """The edge near the line ``start`` -> ``end`` (px), refined (see the module docstring).

    The profiles are of the grey image (the luma weights of B, G, R) where the edge's grey
    step is at least `MIN_CONTRAST`; else of the colours projected on the colour step
    across it (the mean colour 2-4 px on the normal's side minus that on the other side),
    so that an edge between two colours of about equal brightness is found too.
    ``weights``: the channels' weights to use instead, signed to look for an edge brighter
    on the normal's side (a cylinder's far edge: its near edge's, negated). None when too
    few profiles show an edge or its step is below `MIN_CONTRAST`."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    length = float(np.hypot(*(end - start)))
    if length < 2.0:
        return None
    t = (end - start) / length
    n = np.array([-t[1], t[0]])
    along = np.arange(0.5, length, 1.0)
    reach = half_px + CONTRAST_FAR_PX
    offsets = np.arange(-reach, reach + 1e-9, PROFILE_STEP_PX)
    grid = start + along[:, None, None] * t + offsets[None, :, None] * n
    colours, inside = window.sample(grid)
    keep = inside.all(axis=1)
    if keep.sum() < MIN_EDGE_POINTS:
        return None
    colours, along = colours[keep], along[keep]
    if weights is None:
        weights = _weights(_side_step(colours.mean(axis=0)[None], offsets, np.zeros(1))[0])
    weights = np.asarray(weights, float)
    values = colours @ weights  # brighter on the normal's side
    derivative = np.gradient(values, PROFILE_STEP_PX, axis=1)
    signed = np.where(np.abs(offsets) <= half_px, derivative, -np.inf)
    peak = np.argmax(signed, axis=1)
    rows = np.arange(len(peak))
    best = signed[rows, peak]
    d0, d1, d2 = (derivative[rows, np.clip(peak + k, 0, len(offsets) - 1)] for k in (-1, 0, 1))
    curvature = d0 - 2 * d1 + d2
    safe = np.where(np.abs(curvature) > 1e-9, curvature, -1.0)
    shift = np.clip(np.where(np.abs(curvature) > 1e-9, 0.5 * (d0 - d2) / safe, 0.0), -1.0, 1.0)
    offset = offsets[peak] + PROFILE_STEP_PX * shift
    points = start + along[:, None] * t + offset[:, None] * n
    contrast = _side_step(colours, offsets, offset) @ weights
    ok = (best > 0) & (best >= 0.5 * np.median(best)) & (contrast > 0)
    line = _fit(points[ok])
    if line is None:
        return None
    centre, direction, inliers, rms = line
    fitted_contrast = float(np.median(contrast[ok][inliers]))
    if fitted_contrast < MIN_CONTRAST:
        return None
    if direction @ t < 0:
        direction = -direction  # the normal stays n, the side the step is measured to
    pts = points[ok][inliers]
    s = (pts - centre) @ direction
    a, b = centre + s.min() * direction, centre + s.max() * direction
    return EdgeLine(
        (float(a[0]), float(a[1])),
        (float(b[0]), float(b[1])),
        pts,
        fitted_contrast,
        tuple(float(w) for w in weights),
        rms,
    )


LUMA_BGR = np.array([0.114, 0.587, 0.299])  # cv2's BGR -> grey weights


def _weights(step: np.ndarray) -> np.ndarray:
    """The channels' weights for an edge of colour step ``step`` (see `refine_edge`)."""
    if len(step) != 3:
        return np.sign(step[0]) * np.ones(1) if step[0] else np.ones(1)
    grey = float(step @ LUMA_BGR)
    if abs(grey) >= MIN_CONTRAST:
        return np.sign(grey) * LUMA_BGR
    size = float(np.linalg.norm(step))
    return step / size if size > 0 else LUMA_BGR


def _side_step(colours: np.ndarray, offsets: np.ndarray, edge: np.ndarray) -> np.ndarray:
    """Per profile (P, O, C): the mean colour 2-4 px on the normal's side of its edge
    (``edge``, P offsets px) minus that on the other side, (P, C)."""
    rel = offsets[None, :] - edge[:, None]
    far = np.abs(rel)
    band = (far >= CONTRAST_NEAR_PX) & (far <= CONTRAST_FAR_PX)
    plus, minus = (band & (rel > 0)).astype(float), (band & (rel < 0)).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        high = np.einsum("po,poc->pc", plus, colours) / plus.sum(axis=1, keepdims=True)
        low = np.einsum("po,poc->pc", minus, colours) / minus.sum(axis=1, keepdims=True)
    return np.nan_to_num(high - low)


def _fit(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """Total least squares line through ``points``, twice without those far from it:
    (centre, unit direction, inlier mask, RMS px) or None with too few points."""
    inliers = np.ones(len(points), bool)
    for _ in range(3):
        if inliers.sum() < MIN_EDGE_POINTS:
            return None
        chosen = points[inliers]
        centre = chosen.mean(axis=0)
        direction = np.linalg.svd(chosen - centre, full_matrices=False)[2][0]
        normal = np.array([-direction[1], direction[0]])
        residual = np.abs((points - centre) @ normal)
        mad = 1.4826 * np.median(residual[inliers])
        inliers = residual <= max(OUTLIER_PX, 3.0 * mad)
    if inliers.sum() < MIN_EDGE_POINTS:
        return None
    rms = float(np.sqrt(np.mean(((points[inliers] - centre) @ normal) ** 2)))
    return centre, direction, inliers, rms


def _edges_near(
    window: _Window, pixel: tuple[float, float], radius_px: float, wanted: int = 1
) -> list[EdgeLine]:
    """Refined edges whose segment passes within ``radius_px`` of ``pixel``, nearest first:
    the ``wanted`` nearest at least (segments are refined nearest first, until ``wanted``
    edges are nearer than the next segment can be, `LSD_SLACK_PX` allowed for LSD)."""
    segments = _segments(window)
    distances = [_segment_distance(pixel, s) for s in segments]
    order = [i for i in np.argsort(distances) if distances[i] <= radius_px + LSD_SLACK_PX]
    edges: list[tuple[float, EdgeLine]] = []
    for i in order[:MAX_CANDIDATES]:
        nearer = [d for d, _ in edges if d < distances[i] - LSD_SLACK_PX]
        if len(nearer) >= wanted:
            break
        edge = refine_edge(window, segments[i, :2], segments[i, 2:])
        if edge is None:
            continue
        distance = edge.nearest(pixel)[1]
        if distance <= radius_px and all(_other(edge, e) for _, e in edges):
            edges.append((distance, edge))
    edges.sort(key=lambda pair: pair[0])
    return [edge for _, edge in edges]


def _other(a: EdgeLine, b: EdgeLine) -> bool:
    """Whether two refined edges differ (LSD finds an edge once per colour channel)."""
    parallel = abs(float(a.direction @ b.direction)) > math.cos(math.radians(2.0))
    mid = (np.array(a.start) + a.end) / 2
    return not (parallel and abs(b.signed_distance(tuple(mid))) < 0.5)


def nearest_edge(
    image: np.ndarray, pixel: tuple[float, float], radius_px: float = DEFAULT_RADIUS_PX
) -> EdgeLine | None:
    """The strong edge line nearest ``pixel`` within ``radius_px``, refined; else None."""
    window = _Window(image, pixel, radius_px + SEARCH_MARGIN_PX)
    edges = _edges_near(window, pixel, radius_px)
    return edges[0] if edges else None


def snap_edge(
    image: np.ndarray, pixel: tuple[float, float], radius_px: float = DEFAULT_RADIUS_PX
) -> Snap | None:
    """``pixel`` snapped onto the nearest strong edge line within ``radius_px``, or None.

    ``image``: a camera frame, BGR (H, W, 3) or grey (H, W), uint8; ``pixel``: (u, v) px,
    (0, 0) the centre of the top-left pixel."""
    edge = nearest_edge(image, pixel, radius_px)
    if edge is None:
        return None
    point, distance = edge.nearest(pixel)
    return Snap("edge", point, (edge.start, edge.end), edge.contrast, distance)


def snap_corner(
    image: np.ndarray, pixel: tuple[float, float], radius_px: float = DEFAULT_RADIUS_PX
) -> Snap | None:
    """``pixel`` snapped onto the nearest strong corner within ``radius_px``, or None."""
    window = _Window(image, pixel, radius_px + 2 * CORNER_RING_PX + 4)
    if window.empty:
        return None
    local = np.asarray(pixel, float) - window.origin
    mask = np.zeros(window.gray.shape, np.uint8)
    cv2.circle(mask, (round(local[0]), round(local[1])), math.ceil(radius_px) + 1, 255, -1)
    found = cv2.goodFeaturesToTrack(
        window.gray, 16, 0.01, 3, mask=mask, blockSize=5, useHarrisDetector=False
    )
    if found is None:
        return None
    eigen = cv2.cornerMinEigenVal(window.gray, 5, 3)
    corners = found.reshape(-1, 2)
    strong = eigen[corners[:, 1].astype(int), corners[:, 0].astype(int)] >= MIN_CORNER_EIGEN
    if not strong.any():
        return None
    corners = np.ascontiguousarray(corners[strong].reshape(-1, 1, 2), np.float32)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 0.01)
    corners = cv2.cornerSubPix(window.gray, corners, (4, 4), (-1, -1), criteria).reshape(-1, 2)
    best = None
    for corner in corners + window.origin:
        distance = float(np.hypot(*(corner - pixel)))
        ring = _ring_range(window, corner)
        if distance <= radius_px and ring >= MIN_CONTRAST and (best is None or distance < best[1]):
            best = (corner, distance, ring)
    if best is None:
        return None
    corner, distance, ring = best
    return Snap("corner", (float(corner[0]), float(corner[1])), None, ring, distance)


def _ring_range(window: _Window, centre: np.ndarray) -> float:
    """The largest range of a channel's levels on a ring around ``centre``: small on a
    blob's uniform ring."""
    angles = np.linspace(0.0, 2 * math.pi, 32, endpoint=False)
    ring = centre + CORNER_RING_PX * np.column_stack([np.cos(angles), np.sin(angles)])
    values, _ = window.sample(ring)  # (32, channels)
    return float((values.max(axis=0) - values.min(axis=0)).max())


def snap(
    image: np.ndarray,
    pixel: tuple[float, float],
    radius_px: float = DEFAULT_RADIUS_PX,
    kind: Literal["auto", "edge", "corner"] = "auto",
) -> Snap | None:
    """``pixel`` snapped to the image: ``kind`` "edge" or "corner" only that; "auto" a
    corner within half the radius (a corner is the more specific point: every corner lies on
    an edge), else the nearest edge within the radius. None when nothing strong is near."""
    if kind == "edge":
        return snap_edge(image, pixel, radius_px)
    if kind == "corner":
        return snap_corner(image, pixel, radius_px)
    corner = snap_corner(image, pixel, radius_px / 2)
    return corner if corner is not None else snap_edge(image, pixel, radius_px)
