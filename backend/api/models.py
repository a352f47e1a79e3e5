"""Request and response models of the REST API: what a caller may send, with units.

Requests are strict: unknown fields, wrong types and non-finite numbers are refused with
a 422 that names the field (NaN is valid JSON to Python's parser, so it is refused here).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from protocol.messages import N_JOINTS

from ..control.supervisor import Mode
from ..vision.snap import DEFAULT_RADIUS_PX

# Strict scalars: pydantic's lax mode would take "0.1" or true for a velocity and 1 or
# "yes" for a flag; a caller that sends those has made a mistake worth hearing about.
Number = Annotated[float, Field(strict=True)]
Flag = Annotated[bool, Field(strict=True)]
Pixel = tuple[Number, Number]
PerJoint = tuple[(Number,) * N_JOINTS]  # one item per joint, joint 1 first
# Answers give pixels as two-item lists: a valid JSON schema everywhere (a tuple's
# "prefixItems" inside "items" is not valid OpenAPI 3.0 for every tool that reads it).
PixelOut = Annotated[list[float], Field(min_length=2, max_length=2)]
Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]
Valve = Literal["stop", "open", "close"]
CameraName = Literal["left", "right"]

MAX_PIXEL = 100_000.0  # far outside any camera, small enough to stay finite in the math
MAX_SNAP_RADIUS_PX = 48.0  # a snap looks this far from the tap at most


class Request(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Empty(Request):
    """No fields."""


class ImageTapsIn(Request):
    t: Pixel = Field(description="T, the grip centre, [u, v] px of the raw image")
    x: Pixel = Field(description="X, a point along the approach direction, [u, v] px")
    y: Pixel = Field(description="Y, a point along the normal, [u, v] px")


class TapsIn(Request):
    """Three taps on each camera image; (0, 0) is the centre of the top-left pixel."""

    left: ImageTapsIn = Field(description="taps on camera 1's image")
    right: ImageTapsIn = Field(description="taps on camera 2's image")


class EpipolarIn(Request):
    camera: CameraName = Field(description="the view the pixel is in")
    pixel: Pixel = Field(description="[u, v] px in that view's raw image")


class SnapIn(Request):
    camera: CameraName = Field(description="the view the tap is in")
    pixel: Pixel = Field(description="the tap, [u, v] px in that view's raw image")
    radius_px: Annotated[float, Field(strict=True, gt=0.0, le=MAX_SNAP_RADIUS_PX)] = Field(
        DEFAULT_RADIUS_PX, description="snap to structure at most this far from the tap, px"
    )
    kind: Literal["auto", "edge", "corner"] = Field(
        "auto", description="auto: a corner within half the radius, else the nearest edge"
    )


class GoIn(Request):
    plan_id: str = Field(
        pattern=r"^[0-9a-f]{12}$",
        description="the plan_id of the preview being confirmed (POST /plan's answer)",
    )


class ModeIn(Request):
    mode: Mode = Field(description="teleop: joint-by-joint; assist: tap, plan and go")


class ToolPossessionIn(Request):
    holding_tool: Flag = Field(
        description="true: the arm holds the gripping tool (offset T_O + T_tool, eq. 5)"
    )


class TeleopIn(Request):
    velocities_rad_s: PerJoint = Field(
        description=f"joint 1..{N_JOINTS} velocities, rad/s, each within its limit; valid for the "
        "deadman time (0.3 s): repeat at >= 5 Hz to keep moving"
    )
    jaw: Valve = Field("stop", description="jaw valve: open or close while commanded")
    tool: Valve = Field("stop", description="the gripping tool's valve")


class ReleaseIn(Request):
    to: str | None = Field(
        None, max_length=64, description="hand control to this requester instead of freeing it"
    )


class Problem(BaseModel):
    """Every error answer: what was wrong, what is allowed."""

    detail: str = Field(description="what was wrong and what is allowed")
    error: str = Field(description="kind: unauthorized, forbidden, not_in_control, ...")
    collision: dict | None = Field(
        None, description="with 422 collision: the two solids, the clearance, where (docs/api.md)"
    )
    redo: list[dict[str, str]] | None = Field(
        None,
        description="with 422 degenerate_taps: the taps to place again, likeliest first, "
        '[{"camera": "left", "tap": "x"}, ...]',
    )


def problem_response(when: str) -> dict:
    return {"model": Problem, "description": when}


PROBLEMS: dict[int | str, dict] = {
    401: problem_response("no token, or an unknown one (WWW-Authenticate: Bearer)"),
    403: problem_response("the token's role may not do this"),
    409: problem_response("not_in_control, wrong_mode or not_ready: not allowed now"),
    422: problem_response(
        "invalid, degenerate_taps, unreachable, or collision (with the solids and where: "
        "docs/api.md): cannot be carried out"
    ),
    503: problem_response("bus_fault: no fresh feedback from the arm's controller"),
}
"""The error answers every route may give, for the OpenAPI description (errors.py)."""


class Ack(BaseModel):
    ok: bool = True
    detail: str = ""


class PoseOut(BaseModel):
    position_m: Vector3 = Field(description="origin in the base frame, m")
    quaternion_xyzw: Quaternion = Field(description="orientation, unit quaternion (x, y, z, w)")


class FramePixels(BaseModel):
    """A frame drawn into an image: origin and the axis tips 0.1 m from it, px."""

    origin: PixelOut | None
    x: PixelOut | None
    y: PixelOut | None
    z: PixelOut | None


class Overlay(BaseModel):
    object: FramePixels
    goal: FramePixels
    ellipse: list[PixelOut] | None = Field(
        None, description="outline of the 95 % position ellipsoid's image, closed, px"
    )
    cones: dict[str, list[PixelOut] | None] | None = Field(
        None,
        description="x, y, z: the image of each object axis's 95 % cone (0.1 m long), a "
        "convex polygon, px",
    )


class UncertaintyOut(BaseModel):
    """The estimate's first-order uncertainty under the configured tap noise."""

    tap_sigma_px: float = Field(description="the modelled std dev of each tap coordinate, px")
    position_95_mm: Vector3 = Field(
        description="semi-axes of T*'s 95 % ellipsoid, largest first, mm"
    )
    position_95_axes: tuple[Vector3, Vector3, Vector3] = Field(
        description="their unit directions in the base frame, in the same order"
    )
    rotation_95_deg: Vector3 = Field(
        description="for the object's X, Y, Z axes: the angle each lies within (95 %), deg"
    )
    position_cov_m2: tuple[Vector3, Vector3, Vector3] = Field(
        description="T*'s covariance, base frame, m^2"
    )
    rotation_cov_rad2: tuple[Vector3, Vector3, Vector3] = Field(
        description="the covariance of the small rotation vector from the true frame to the "
        "estimated one, object frame, rad^2"
    )
    sign_margin_px: dict[str, tuple[float, float]] = Field(
        description="x, y: the tap's offset from T along the axis, left and right view, px"
    )


class TargetOut(BaseModel):
    """An estimated object pose (eqs. 1-4), its quality, and the eq. 6 goal."""

    position_m: Vector3 = Field(description="T*, the object origin, m")
    rotation: tuple[Vector3, Vector3, Vector3] = Field(description="R = [n_X, n_Y, n_Z], rows")
    quaternion_xyzw: Quaternion
    ray_gap_mm: float = Field(description="distance between the two rays through T, mm")
    plane_angle_x_deg: float = Field(description="angle between the two planes of X, deg")
    plane_angle_y_deg: float = Field(description="angle between the two planes of Y, deg")
    kept: str = Field(description="the axis eq. 3 keeps as it was estimated")
    holding_tool: bool
    offset_mm: float = Field(description="T_O (+ T_tool when holding the tool), mm")
    goal: PoseOut = Field(description="the TCP goal in front of the object (eq. 6)")
    uncertainty: UncertaintyOut | None = Field(
        None, description="the estimate's 95 % bounds under the modelled tap noise"
    )
    overlay: dict[str, Overlay] = Field(description="the frames projected into each view")


class PathSampleOut(BaseModel):
    t_s: float
    position_m: Vector3


class PreviewOut(BaseModel):
    duration_s: float
    samples: list[PathSampleOut] = Field(description="TCP path, every 0.1 s and the end")
    path: dict[str, list[PixelOut | None]] = Field(
        description="the TCP path projected into each view, px (null behind the camera)"
    )
    min_sigma: float = Field(description="closest approach to a singularity on the path")
    max_check_error_mm: float = Field(description="largest IK error of the pre-check, mm")
    goal: PoseOut
    plan_id: str = Field(description="this preview's id: Go must send it back to run it")


class EpipolarOut(BaseModel):
    camera: CameraName = Field(description="the view the curve is drawn in")
    points: list[PixelOut] = Field(description="the curve, px, inside that image")


class SnapOut(BaseModel):
    camera: CameraName = Field(description="the view snapped in")
    sequence: int = Field(description="the camera frame snapped on (its X-Sequence)")
    snapped: PixelOut | None = Field(description="the snapped point, px; null: nothing near")
    line: list[PixelOut] | None = Field(
        description="an edge's two end points, px (null for a corner or nothing)"
    )
    kind: Literal["edge", "corner"] | None
    strength: float | None = Field(description="the edge's or corner's contrast, grey levels")
    distance_px: float | None = Field(description="from the tap to the snapped point, px")


class ControlOut(BaseModel):
    holder: str | None
    holder_role: str | None
    since_s: float | None = Field(description="held for, s")
    handover_request: dict | None
