"""Least-squares refinement of a touch estimate over all its taps.

The plain estimator (`touch.estimate_pose`, eqs. 1-4) uses each tap once and in a fixed
way: T* from the two rays through T, each axis from the two planes through T and its tap,
then eq. 3 throws away part of one axis. None of that weighs the taps by what they tell:
with the rig's cameras 2.5 m away on a 1 m baseline its rotation error is several times
what the taps allow. The refinement fits the 6-DOF pose to all the taps at once:

- T, in each view: the 2-D reprojection error of the frame's origin (2 residuals);
- every tap on the X (or Y) axis, in each view: its distance to the image of the 3-D line
  through the origin along n_X (n_Y) (1 residual), so any number of taps along an axis
  can be used (`taps.AxisTaps`).

The residuals are taken on the undistorted image plane, where the image of a 3-D line is
exactly straight, and each is weighted to px of the raw image by the lens's local
Jacobian (the inverse of OpenCV's projection Jacobian at the tap), then divided by
sigma (``tap_sigma_px``): each residual has unit variance under the taps' noise model, to
first order. `scipy.optimize.least_squares` minimises their sum of squares over the
position (3, m) and a rotation vector increment (3, rad, object frame: ``R = R0
exp([d]x)``) from the plain estimate, whose axes' signs it keeps (the line residuals do
not see them). At the solution the estimate's covariance is ``(J^T J)^-1``, J the
Jacobian of the weighted residuals: the least-squares counterpart of the plain
estimate's first-order propagation (`uncertainty`), and its minimum-variance one; widened
by the fit's chi-square per degree of freedom where that exceeds one (the taps scatter
more than the model says: the a posteriori variance factor).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .camera import Camera
from .errors import SIDES, DegenerateTaps
from .sign import axis_margin_px
from .taps import DEFAULT_CONFIG, EstimationConfig, PoseEstimate, PoseUncertainty, Taps
from .touch import estimate_pose
from .uncertainty import summarise

JACOBIAN_STEP = 1e-7  # central-difference step for the covariance, m and rad
FIT_STEP = 1e-8  # forward-difference step of the fit's Jacobian, m and rad


class _ViewTaps(NamedTuple):
    """One view's taps, undistorted, with the weights turning residuals into px."""

    camera: Camera
    t: np.ndarray  # (2,) T undistorted, normalised coordinates
    t_weight: np.ndarray  # (2, 2) d(pixel)/d(normalised) at T
    line_axes: np.ndarray  # (k,) 0 for a tap on X, 1 on Y
    line_taps: np.ndarray  # (k, 2) the axis taps undistorted
    line_weights: np.ndarray  # (k, 2, 2) A = d(normalised)/d(pixel) at each
    keys: list[tuple[str, str]]  # (side, key) of T, then of each axis tap


def refine_pose(
    left: Camera,
    right: Camera,
    taps: Taps,
    config: EstimationConfig | None = None,
    initial: PoseEstimate | None = None,
) -> PoseEstimate:
    """The least-squares pose from all the taps, with its uncertainty ``(J^T J)^-1``.

    ``initial``: the plain estimate to start from (`estimate_pose`, whose refusals
    stand), computed when not given. The result keeps the plain estimate's quality
    figures (ray gap, plane angles, kept axis) and carries a `PoseUncertainty` whose
    Jacobian maps the taps (px, two columns each: the six in their order, then the
    extra ones) to the pose. Not checked against the refusal rules: `checked.checked_refined`.
    """
    config = DEFAULT_CONFIG if config is None else config
    initial = estimate_pose(left, right, taps, config) if initial is None else initial
    return fit(view_taps(left, right, taps), initial, config)[0]


def fit(
    views: list[_ViewTaps], initial: PoseEstimate, config: EstimationConfig
) -> tuple[PoseEstimate, float]:
    """`refine_pose` from the views' taps (`view_taps`) and a start: the refined estimate
    and its chi-square (the sum of the squared residuals in units of sigma)."""
    rotation0 = initial.rotation

    def fun(params: np.ndarray) -> np.ndarray:
        return batch_residuals(views, *_poses(rotation0, params[None]))[0]

    def jac(params: np.ndarray) -> np.ndarray:
        # Forward differences, the six steps and the point in one batch: a residual costs
        # mostly NumPy's per-call overhead, so seven poses cost about what one does.
        stepped = params + np.vstack([np.zeros(6), FIT_STEP * np.eye(6)])
        r = batch_residuals(views, *_poses(rotation0, stepped))
        return ((r[1:] - r[0]) / FIT_STEP).T

    start = np.concatenate([initial.position, np.zeros(3)])
    solution = least_squares(fun, start, jac=jac, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    position = solution.x[:3]
    rotation = _rotated(rotation0, solution.x[3:])
    chi2 = float(2.0 * solution.cost) / config.tap_sigma_px**2
    # The a posteriori variance factor: taps scattered more than the model says (chi-square
    # above its degrees of freedom) widen the covariance by as much, never narrow it.
    dof = solution.fun.size - 6
    sigma = (
        config.tap_sigma_px * math.sqrt(max(1.0, chi2 / dof)) if dof > 0 else config.tap_sigma_px
    )
    weighted = jacobian(views, position, rotation) / sigma
    uncertainty = _uncertainty(views, weighted, position, rotation, initial, sigma)
    refined = replace(initial, position=position, rotation=rotation, uncertainty=uncertainty)
    return refined, chi2


def residuals(views: list[_ViewTaps], position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The residuals, px of the raw image: per view T's 2-D error, then each axis tap's
    signed distance to its axis's image."""
    return batch_residuals(views, position[None], rotation[None])[0]


def batch_residuals(
    views: list[_ViewTaps], positions: np.ndarray, rotations: np.ndarray
) -> np.ndarray:
    """`residuals` of B poses at once: positions (B, 3), rotations (B, 3, 3) -> (B, n)."""
    out = []
    for view in views:
        camera = view.camera
        q = (positions - camera.centre) @ camera.R  # the origin in the camera frame (B, 3)
        out.append((q[:, :2] / q[:, 2:] - view.t) @ view.t_weight.T)
        # The plane through the camera centre and an axis's 3-D line: its normal m gives
        # the line's image m . [x, y, 1] = 0 on the undistorted plane.
        axes = np.einsum("ji,bjk->bik", camera.R, rotations[:, :, :2])[:, :, view.line_axes]
        m = _cross(q[:, :, None], axes)  # (B, 3, k)
        scale = np.hypot(m[:, 0], m[:, 1])
        g = m[:, :2] / scale[:, None]
        distance = np.einsum("bik,ki->bk", g, view.line_taps) + m[:, 2] / scale
        # In px: the tap's noise across the line is sigma |A^T g|, A = d(normalised)/d(px).
        across = np.einsum("kjl,bjk->bkl", view.line_weights, g)
        out.append(distance / np.hypot(across[..., 0], across[..., 1]))
    return np.concatenate(out, axis=1)


def jacobian(views: list[_ViewTaps], position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """d(residuals)/d[position, rotation increment] at the pose, by central differences."""
    steps = JACOBIAN_STEP * np.vstack([np.eye(6), -np.eye(6)])
    offsets, rotations = _poses(rotation, steps)
    r = batch_residuals(views, position + offsets, rotations)
    return ((r[:6] - r[6:]) / (2 * JACOBIAN_STEP)).T


def _poses(rotation0: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (B, 3) and rotations (B, 3, 3) of parameter rows [position, increment]."""
    turns = Rotation.from_rotvec(params[:, 3:]).as_matrix()
    return params[:, :3], rotation0 @ turns


def _uncertainty(
    views: list[_ViewTaps],
    weighted: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    initial: PoseEstimate,
    sigma: float,
) -> PoseUncertainty:
    """The pose's uncertainty from the weighted Jacobian: ``G = (J^T J)^-1 J^T W / sigma``
    maps the taps (px) to the pose, W the residuals' unit gradients in the taps, so that
    ``sigma^2 G G^T = (J^T J)^-1``."""
    keys = [key for view in views for key in view.keys]
    to_taps = np.zeros((weighted.shape[0], 2 * len(keys)))
    row = column = 0
    for view in views:
        to_taps[row : row + 2, column : column + 2] = -np.eye(2)
        row, column = row + 2, column + 2
        for axis, weight in zip(view.line_axes, view.line_weights, strict=True):
            m = _line_normal(view.camera, position, rotation, int(axis))
            across = weight.T @ m
            to_taps[row, column : column + 2] = across / np.linalg.norm(across)
            row, column = row + 1, column + 2
    try:
        normal_inverse = np.linalg.inv(weighted.T @ weighted)
    except np.linalg.LinAlgError:
        normal_inverse = np.full((6, 6), np.nan)
    gain = normal_inverse @ weighted.T @ to_taps / sigma
    margins, evidence = _sign_margins(views, position, rotation)
    plane_angles = (initial.plane_angle_x_rad, initial.plane_angle_y_rad)
    base = summarise(gain, sigma, margins, evidence, plane_angles)
    return replace(base, tap_keys=tuple(keys))


def _line_normal(
    camera: Camera, position: np.ndarray, rotation: np.ndarray, axis: int
) -> np.ndarray:
    """The unit normal (2,) of an axis's image line on the undistorted plane."""
    q = camera.R.T @ (position - camera.centre)
    m = np.cross(q, camera.R.T @ rotation[:, axis])
    return m[:2] / math.hypot(m[0], m[1])


def _sign_margins(views: list[_ViewTaps], position: np.ndarray, rotation: np.ndarray):
    """Per axis (X, Y) and view: the offset of the axis's first tap from T along the
    axis's image, and that image's evidence (`sign.axis_margin_px`), at the refined pose."""
    margins, evidence = [], []
    for axis in (0, 1):
        pairs = []
        for view in views:
            tap = view.line_taps[list(view.line_axes).index(axis)].tolist()
            n = rotation[:, axis].tolist()
            pairs.append(axis_margin_px(view.camera, position.tolist(), n, view.t.tolist(), tap))
        margins.append((pairs[0][0], pairs[1][0]))
        evidence.append((pairs[0][1], pairs[1][1]))
    return tuple(margins), tuple(evidence)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b along axis 1 (np.cross costs several times more on arrays this small)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _rotated(rotation: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """``rotation exp([increment]x)``, the increment in the object frame."""
    return rotation @ cv2.Rodrigues(np.asarray(increment, dtype=float))[0]


def view_taps(left: Camera, right: Camera, taps: Taps) -> list[_ViewTaps]:
    """Each view's taps undistorted (as the estimator does), with their lens Jacobians."""
    views = []
    for side, camera, image, extra in zip(
        SIDES,
        (left, right),
        (taps.left, taps.right),
        (taps.left_extra, taps.right_extra),
        strict=True,
    ):
        pixels = [image.t, image.x, *extra.x, image.y, *extra.y]
        axes = [0] * (1 + len(extra.x)) + [1] * (1 + len(extra.y))
        try:
            pixels = np.array([[float(c) for c in p] for p in pixels])
        except (TypeError, ValueError):
            raise DegenerateTaps(f"the {side} taps must be (u, v) pixels") from None
        if pixels.shape[1:] != (2,) or not np.all(np.isfinite(pixels)):
            raise DegenerateTaps(f"the {side} taps must be finite (u, v) pixels")
        normalised = camera.undistort(pixels)
        on_plane = np.hstack([normalised, np.ones((len(normalised), 1))]).reshape(-1, 1, 3)
        _, d_project = cv2.projectPoints(on_plane, np.zeros(3), np.zeros(3), camera.K, camera.dist)
        to_pixel = [d_project[2 * i : 2 * i + 2, 3:5] for i in range(len(pixels))]
        weights = np.array([np.linalg.inv(d) for d in to_pixel[1:]])
        keys = [(side, "t")] + [(side, "xy"[axis]) for axis in axes]
        views.append(
            _ViewTaps(
                camera, normalised[0], to_pixel[0], np.array(axes), normalised[1:], weights, keys
            )
        )
    return views
