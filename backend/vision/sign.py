"""The direction of an estimated axis (paper eq. 2, and the robust two-camera vote).

The plane intersection of Sec. 3.2 gives an axis up to its sign. Eq. 2 fixes the sign with
camera 1 only, ``n' = n sgn(n . (P_X1 - P_T1))``. That compares the axis with the tap
direction as if the projection were orthographic: when the axis points nearly along
camera 1's line of sight, perspective moves its image away from the image centre whatever
its lateral component, and eq. 2 flips it (about 0.4 % of random poses). The robust rule
projects the axis properly, in both cameras, and lets them vote.
"""

from __future__ import annotations

from collections.abc import Sequence

from ._vec import Vec
from .camera import Camera
from .errors import DegenerateTaps

SIGN_STEP_M = 0.05  # the evidence is the image length of this much of the axis at T*

Point2 = Sequence[float]


def axis_evidence_px(camera: Camera, t_star: Vec, n: Vec, tap_t: Point2, tap_x: Point2) -> float:
    """Signed image length, px, of SIGN_STEP_M of the axis n at T*; + = along T -> X.

    The axis is projected into the undistorted image by the exact pinhole derivative of
    T* + lambda n at lambda = 0, ``(n_xy - p n_z) / Z`` in normalised coordinates (p, Z:
    T* in the camera frame), so no point of the axis can fall behind the camera.
    ``tap_t``, ``tap_x``: the undistorted normalised taps of that image.
    """
    gx, gy, ox, oy = _axis_and_tap_px(camera, t_star, n, tap_t, tap_x)
    length = (gx * gx + gy * gy) ** 0.5
    return length if gx * ox + gy * oy >= 0.0 else -length


def axis_margin_px(
    camera: Camera, t_star: Vec, n: Vec, tap_t: Point2, tap_x: Point2
) -> tuple[float, float]:
    """How far the tap X lies from T along the image of the axis n at T*, px, signed (+ on
    the side n points to), and the evidence ``|axis_evidence_px|`` of that image.

    Tap noise moves this offset by about sqrt(2) sigma (T's and X's share along the axis):
    the sign a camera gives an axis is only as sure as the offset is large against that.
    Zero offset when the axis has no image (it points straight at the camera).
    """
    gx, gy, ox, oy = _axis_and_tap_px(camera, t_star, n, tap_t, tap_x)
    length = (gx * gx + gy * gy) ** 0.5
    return ((gx * ox + gy * oy) / length if length > 0.0 else 0.0), length


def _axis_and_tap_px(
    camera: Camera, t_star: Vec, n: Vec, tap_t: Point2, tap_x: Point2
) -> tuple[float, float, float, float]:
    """The image of SIGN_STEP_M of the axis at T* and the tap offset X - T, both px."""
    (r0, r1, r2), c = camera.rows_R, camera.centre_xyz
    fx, fy = camera.focal_px
    d = (t_star[0] - c[0], t_star[1] - c[1], t_star[2] - c[2])
    # Camera-frame coordinates: R^T v, i.e. the dot products with R's columns.
    px = d[0] * r0[0] + d[1] * r1[0] + d[2] * r2[0]
    py = d[0] * r0[1] + d[1] * r1[1] + d[2] * r2[1]
    z = d[0] * r0[2] + d[1] * r1[2] + d[2] * r2[2]
    nx = n[0] * r0[0] + n[1] * r1[0] + n[2] * r2[0]
    ny = n[0] * r0[1] + n[1] * r1[1] + n[2] * r2[1]
    nz = n[0] * r0[2] + n[1] * r1[2] + n[2] * r2[2]
    gx = fx * (nx - px / z * nz) / z * SIGN_STEP_M
    gy = fy * (ny - py / z * nz) / z * SIGN_STEP_M
    return gx, gy, fx * (tap_x[0] - tap_t[0]), fy * (tap_x[1] - tap_t[1])


def paper_sign(camera: Camera, n: Vec, tap_t: Point2, tap_x: Point2) -> float:
    """Eq. 2 with camera 1: sgn(n . (P_X1 - P_T1)), +1 where the product is exactly 0.

    P_X1 - P_T1 = R_1 [dx, dy, 0] (eq. 1), so the product is (R_1^T n)_xy . [dx, dy].
    """
    r0, r1, r2 = camera.rows_R
    nx = n[0] * r0[0] + n[1] * r1[0] + n[2] * r2[0]
    ny = n[0] * r0[1] + n[1] * r1[1] + n[2] * r2[1]
    return 1.0 if nx * (tap_x[0] - tap_t[0]) + ny * (tap_x[1] - tap_t[1]) >= 0.0 else -1.0


def robust_sign(votes: tuple[float, float], min_evidence_px: float, name: str, axis: str) -> float:
    """+1 or -1 from the two cameras' signed evidence (`axis_evidence_px`), px.

    A camera is confident when its evidence is at least ``min_evidence_px``. The sign is
    that of the evidence-weighted vote (the sum); `DegenerateTaps` when neither camera is
    confident, or both are and they disagree.
    """
    confident = [abs(v) >= min_evidence_px and v != 0.0 for v in votes]
    if (all(confident) and votes[0] * votes[1] > 0.0) or confident.count(True) == 1:
        return 1.0 if votes[0] + votes[1] > 0.0 else -1.0
    evidence = f"{abs(votes[0]):.1f} px left, {abs(votes[1]):.1f} px right"
    # The view that sees more of the axis first: a new tap there tells the most.
    sides = ("left", "right") if abs(votes[0]) >= abs(votes[1]) else ("right", "left")
    redo = [(side, name.lower()) for side in sides]
    if not any(confident):
        raise DegenerateTaps(
            f"the {axis} axis points almost along both cameras' lines of sight (5 cm of it "
            f"spans {evidence}, at least {min_evidence_px} px needed in one image): its "
            f"direction cannot be told from the taps; tap {name} where the axis is seen side-on",
            redo,
        )
    raise DegenerateTaps(
        f"the cameras disagree on the direction of the {axis} axis ({evidence}): {name} "
        f"lies on opposite sides of T in the two images; one of them is on the wrong side: "
        f"tap {name} again in that view, on the same side of T as in the other",
        redo,
    )
