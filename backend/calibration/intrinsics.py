"""One camera's intrinsics from board views, and the stereo pair's extrinsics.

`calibrate_camera` is `cv2.calibrateCamera` (Zhang's method and Levenberg-Marquardt on the
reprojection error) for the pinhole K and OpenCV's plumb_bob distortion
``[k1, k2, p1, p2, k3]``; `calibrate_stereo` is `cv2.stereoCalibrate` on the views both
cameras saw, with each camera's intrinsics held (or refined with ``refine``). Both check
their input first and say what is missing (`CalibrationError`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from .detect import MIN_CORNERS, Detection
from .errors import CalibrationError

MIN_VIEWS = 8  # of the board, per camera: K, five distortion terms and each view's pose
MIN_FULL_VIEWS = 1  # the whole board at least once, so that no corner id is a guess
MIN_STEREO_VIEWS = 5
TERM = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
OUTLIER_PX = 1.0  # a corner this far (and 4 x the RMS) from the first fit's projection ...
OUTLIER_RMS = 4.0  # ... is a mis-detection (a blurred or half-hidden corner): left out


@dataclass(frozen=True)
class Intrinsics:
    """One camera's result: ``K`` 3x3 px, ``dist`` (5,) plumb_bob, the RMS reprojection
    error over all corners (px), per view its RMS (px) and its pose (board -> camera:
    rvec, tvec m), and which of the given views were used (their indices)."""

    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    view_rms_px: list[float]
    rvecs: list[np.ndarray]
    tvecs: list[np.ndarray]
    views: list[int]
    std_K: np.ndarray = field(default_factory=lambda: np.zeros(4))
    """Standard deviations of fx, fy, cx, cy from the fit's covariance, px."""
    outliers: int = 0
    """Corners the first fit found to be mis-detected, left out of the second."""
    detections: list[Detection] = field(default_factory=list)
    """The views used (`views`), without their outlying corners."""


@dataclass(frozen=True)
class Stereo:
    """The right camera's pose in the left camera's frame, ``R`` 3x3 and ``T`` (3,) m
    (x_right = R x_left + T), the RMS over both cameras' corners (px), per view its RMS,
    the views used (indices into the pairs given)."""

    R: np.ndarray
    T: np.ndarray
    rms_px: float
    view_rms_px: list[float]
    views: list[int]
    left: Intrinsics
    right: Intrinsics


def _usable(detections: Sequence[Detection | None]) -> list[int]:
    return [i for i, d in enumerate(detections) if d is not None and d.usable()]


def calibrate_camera(
    detections: Sequence[Detection | None],
    image_size: tuple[int, int],
    *,
    name: str = "camera",
    fix_k3: bool = False,
) -> Intrinsics:
    """Intrinsics from the board's views (None: the board not seen in that one).

    ``image_size`` (width, height) px. Raises `CalibrationError` with fewer than
    `MIN_VIEWS` usable views or none of the whole board.
    """
    used = _usable(detections)
    if len(used) < MIN_VIEWS:
        raise CalibrationError(
            f"{name}: {len(used)} usable view(s) of the board; at least {MIN_VIEWS} are needed "
            f"(each with {MIN_CORNERS}+ corners not on one line), at different tilts and across "
            "the image"
        )
    full = sum(detections[i].full for i in used)
    if full < MIN_FULL_VIEWS:
        raise CalibrationError(
            f"{name}: the board was never fully seen (every corner in one view); show all of "
            f"it at least {MIN_FULL_VIEWS} time(s)"
        )
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    views = [detections[i] for i in used]
    rms, K, dist, rvecs, tvecs, _, _, _ = _fit(views, image_size, flags)
    kept, outliers = [], 0
    for i, view, rvec, tvec in zip(used, views, rvecs, tvecs, strict=True):
        uv, _ = cv2.projectPoints(view.points_m, rvec, tvec, K, dist)
        error = np.linalg.norm(uv.reshape(-1, 2) - view.pixels, axis=1)
        good = error <= max(OUTLIER_PX, OUTLIER_RMS * rms)
        outliers += int((~good).sum())
        trimmed = Detection(view.ids[good], view.pixels[good], view.points_m[good], view.full)
        if trimmed.usable():
            kept.append((i, trimmed))
    if len(kept) < MIN_VIEWS:
        raise CalibrationError(
            f"{name}: {len(kept)} view(s) left once mis-detected corners are left out; at least "
            f"{MIN_VIEWS} are needed (see the coverage picture)"
        )
    used, views = [i for i, _ in kept], [v for _, v in kept]
    rms, K, dist, rvecs, tvecs, std_intrinsics, _, per_view = _fit(views, image_size, flags)
    return Intrinsics(
        image_size=tuple(image_size),
        K=K,
        dist=dist.ravel()[:5].copy(),
        rms_px=float(rms),
        view_rms_px=[float(e) for e in per_view.ravel()],
        rvecs=[r.ravel() for r in rvecs],
        tvecs=[t.ravel() for t in tvecs],
        views=used,
        std_K=std_intrinsics.ravel()[:4].copy(),
        outliers=outliers,
        detections=views,
    )


def _fit(views: Sequence[Detection], image_size: tuple[int, int], flags: int) -> tuple:
    objects = [v.points_m.astype(np.float32).reshape(-1, 1, 3) for v in views]
    pixels = [v.pixels.astype(np.float32).reshape(-1, 1, 2) for v in views]
    return cv2.calibrateCameraExtended(
        objects, pixels, image_size, None, None, flags=flags, criteria=TERM
    )


def common(left: Detection, right: Detection) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The corners both saw: board points (N, 3), left pixels, right pixels (N, 2)."""
    shared, li, ri = np.intersect1d(left.ids, right.ids, return_indices=True)
    del shared
    return left.points_m[li], left.pixels[li], right.pixels[ri]


def calibrate_stereo(
    pairs: Sequence[tuple[Detection | None, Detection | None]],
    left: Intrinsics,
    right: Intrinsics,
    *,
    refine: bool = False,
    fix_k3: bool = False,
) -> Stereo:
    """The right camera's pose in the left's from the views both saw (``pairs``: per view
    the left and right detections). With ``refine`` the intrinsics are refined too (k3
    held with ``fix_k3``)."""
    used, objects, left_px, right_px = [], [], [], []
    trimmed_left = dict(zip(left.views, left.detections, strict=True))
    trimmed_right = dict(zip(right.views, right.detections, strict=True))
    for i, (a, b) in enumerate(pairs):
        if a is None or b is None:
            continue
        a, b = trimmed_left.get(i, a), trimmed_right.get(i, b)
        points, pa, pb = common(a, b)
        if len(points) < MIN_CORNERS:
            continue
        used.append(i)
        objects.append(points.astype(np.float32).reshape(-1, 1, 3))
        left_px.append(pa.astype(np.float32).reshape(-1, 1, 2))
        right_px.append(pb.astype(np.float32).reshape(-1, 1, 2))
    if len(used) < MIN_STEREO_VIEWS:
        raise CalibrationError(
            f"stereo: the board was seen by both cameras at once in {len(used)} view(s) "
            f"(6+ common corners); at least {MIN_STEREO_VIEWS} are needed"
        )
    flags = cv2.CALIB_USE_INTRINSIC_GUESS if refine else cv2.CALIB_FIX_INTRINSIC
    flags |= cv2.CALIB_FIX_K3 if fix_k3 else 0
    result = cv2.stereoCalibrateExtended(
        objects,
        left_px,
        right_px,
        left.K.copy(),
        left.dist.copy(),
        right.K.copy(),
        right.dist.copy(),
        left.image_size,
        np.eye(3),
        np.zeros((3, 1)),
        flags=flags,
        criteria=TERM,
    )
    rms, K1, d1, K2, d2, R, T, _, _, _, _, per_view = result
    if refine:
        left = _replaced(left, K1, d1)
        right = _replaced(right, K2, d2)
    view_rms = np.sqrt((per_view**2).mean(axis=1))
    return Stereo(R, T.ravel(), float(rms), [float(e) for e in view_rms], used, left, right)


def _replaced(intrinsics: Intrinsics, K: np.ndarray, dist: np.ndarray) -> Intrinsics:
    values = dict(intrinsics.__dict__)
    values.update(K=K, dist=dist.ravel()[:5].copy())
    return Intrinsics(**values)
