"""The cameras' calibration (``[cameras]`` in rig.toml), shared by the emulator and the backend.

The emulator renders its images with it; the backend estimates poses with it, or with
``[backend.cameras]`` when a study models calibration error. Conventions:

- base frame: the arm base, x forward (out of the ROV front), y left, z up;
- camera frame (OpenCV/ROS optical): z forward along the optical axis, x right, y down;
- intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in px, pixel centres at integer
  coordinates; distortion OpenCV plumb_bob ``[k1, k2, p1, p2, k3]``;
- extrinsics: the camera's pose in the base frame, the optical centre ``position_m`` and the
  orientation ``R_base_camera`` whose columns are the camera axes in base coordinates, given
  either as a quaternion or as a point the camera looks at.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field, field_validator, model_validator
from scipy.spatial.transform import Rotation

from .camera_sources import EMULATOR_SOURCES, source_kind
from .config import Section

QUATERNION_NORM_TOLERANCE = 1e-3  # hand-written quaternions (0.7071, ...) are accepted
MIN_LOOK_DISTANCE_M = 0.01
MIN_LOOK_ANGLE_FROM_VERTICAL_DEG = 1.0  # image "up" is undefined looking straight up or down
BASE_Z = np.array([0.0, 0.0, 1.0])

Vector3 = list[float]


def look_at_rotation(position_m: Vector3, target_m: Vector3) -> np.ndarray:
    """R_base_camera of a camera at ``position_m`` looking at ``target_m``, image up ~ base +z.

    Camera z is the unit vector to the target; camera y (image down) is minus the part of
    base +z orthogonal to it; x = y x z completes a right-handed frame.
    """
    z = np.asarray(target_m, float) - np.asarray(position_m, float)
    z /= np.linalg.norm(z)
    up = BASE_Z - (BASE_Z @ z) * z
    y = -up / np.linalg.norm(up)
    return np.column_stack([np.cross(y, z), y, z])


class CameraCalibration(Section):
    """One camera: image size, pinhole intrinsics, plumb_bob distortion and pose in the base."""

    width: int = Field(ge=64, le=1280, description="image width, px")
    height: int = Field(ge=48, le=720, description="image height, px")
    fx: float = Field(ge=10.0, le=20000.0, description="focal length along image x, px")
    fy: float = Field(ge=10.0, le=20000.0, description="focal length along image y, px")
    cx: float = Field(ge=0.0, le=1280.0, description="principal point, image x, px")
    cy: float = Field(ge=0.0, le=720.0, description="principal point, image y, px")
    distortion: list[float] = Field(
        default=[0.0] * 5,
        min_length=5,
        max_length=5,
        description="OpenCV plumb_bob distortion [k1, k2, p1, p2, k3], dimensionless",
    )
    position_m: Vector3 = Field(
        min_length=3, max_length=3, description="optical centre in the base frame, m"
    )
    orientation_xyzw: list[float] | None = Field(
        default=None,
        min_length=4,
        max_length=4,
        description="R_base_camera as a unit quaternion, scipy order [x, y, z, w]",
    )
    look_at_m: Vector3 | None = Field(
        default=None,
        min_length=3,
        max_length=3,
        description="point in the base frame on the optical axis, m (image up ~ base +z)",
    )
    source: str | None = Field(
        default=None,
        max_length=2048,
        description="where its pictures come from: an MJPEG http(s):// URL, rtsp(s)://, an "
        ".sdp file (RTP) or a V4L2 device /dev/videoN (docs/camera-sources.md); "
        "[backend.streams] left/right override it for the backend",
    )

    @field_validator("source")
    @classmethod
    def _known_source(cls, source: str | None) -> str | None:
        if source is not None:
            source_kind(source)
        return source

    @model_validator(mode="after")
    def _check(self) -> CameraCalibration:
        if not 0.0 <= self.cx <= self.width or not 0.0 <= self.cy <= self.height:
            raise ValueError(
                f"principal point ({self.cx}, {self.cy}) px must lie inside the "
                f"{self.width}x{self.height} image"
            )
        values = [*self.distortion, *self.position_m]
        values += [*(self.orientation_xyzw or []), *(self.look_at_m or [])]
        if not all(math.isfinite(v) for v in values):
            raise ValueError("distortion, position_m, orientation_xyzw, look_at_m must be finite")
        if any(abs(k) > 10.0 for k in self.distortion):
            raise ValueError(
                f"distortion coefficients must lie in [-10, 10], got {self.distortion}"
            )
        if (self.orientation_xyzw is None) == (self.look_at_m is None):
            raise ValueError(
                "give exactly one of orientation_xyzw (unit quaternion x, y, z, w) or look_at_m "
                "(a point the camera looks at), "
                + ("got both" if self.look_at_m is not None else "got neither")
            )
        if self.orientation_xyzw is not None:
            norm = math.sqrt(sum(q * q for q in self.orientation_xyzw))
            if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
                raise ValueError(
                    f"orientation_xyzw must be a unit quaternion (norm 1 +- "
                    f"{QUATERNION_NORM_TOLERANCE}), got norm {norm:.6g}"
                )
        else:
            self._check_look_at()
        return self

    def _check_look_at(self) -> None:
        axis = np.subtract(self.look_at_m, self.position_m)
        distance = float(np.linalg.norm(axis))
        if distance < MIN_LOOK_DISTANCE_M:
            raise ValueError(
                f"look_at_m must be at least {MIN_LOOK_DISTANCE_M} m from position_m, "
                f"got {distance:.4g} m"
            )
        from_vertical = math.degrees(math.acos(min(1.0, abs(axis[2]) / distance)))
        if from_vertical < MIN_LOOK_ANGLE_FROM_VERTICAL_DEG:
            raise ValueError(
                f"look_at_m makes the camera look {from_vertical:.2f} deg from vertical; image up "
                f"is undefined below {MIN_LOOK_ANGLE_FROM_VERTICAL_DEG} deg: use orientation_xyzw"
            )

    def K(self) -> np.ndarray:
        """The 3x3 camera matrix, px."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def dist(self) -> np.ndarray:
        """The plumb_bob distortion coefficients [k1, k2, p1, p2, k3], shape (5,)."""
        return np.array(self.distortion, dtype=float)

    def R_base_camera(self) -> np.ndarray:
        """The camera's orientation: 3x3, columns = camera x, y, z axes in base coordinates."""
        if self.orientation_xyzw is not None:
            return Rotation.from_quat(self.orientation_xyzw).as_matrix()  # normalises
        return look_at_rotation(self.position_m, self.look_at_m)

    def t_base_camera(self) -> np.ndarray:
        """The optical centre in the base frame, m, shape (3,)."""
        return np.array(self.position_m, dtype=float)

    def T_base_camera(self) -> np.ndarray:
        """The camera's pose in the base frame, 4x4 (camera coordinates to base)."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R_base_camera(), self.t_base_camera()
        return T


def _default(y_m: float, side: str) -> CameraCalibration:
    return CameraCalibration(
        width=640,
        height=480,
        fx=520.0,
        fy=520.0,
        cx=319.5,
        cy=239.5,
        distortion=[-0.08, 0.01, 0.0, 0.0, 0.0],
        position_m=[-0.2, y_m, 0.75],
        look_at_m=[1.4, 0.0, -0.9],
        source=EMULATOR_SOURCES[side],
    )


DEFAULT_LEFT = _default(0.5, "left")
DEFAULT_RIGHT = _default(-0.5, "right")


class Cameras(Section):
    """The stereo pair used for touch input; ``left`` is the paper's camera 1."""

    left: CameraCalibration = Field(
        default=DEFAULT_LEFT, description="camera 1: on the ROV frame, left of and above the base"
    )
    right: CameraCalibration = Field(
        default=DEFAULT_RIGHT, description="camera 2: on the ROV frame, right of and above the base"
    )


DEFAULT_CAMERAS = Cameras()
