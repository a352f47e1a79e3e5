"""What a calibration writes: rig.toml's ``[cameras]`` section and ROS camera_info files.

The section has the keys `protocol.cameras.CameraCalibration` reads, the orientation as
``orientation_xyzw`` (scipy order). A camera_info file is ROS's
(sensor_msgs/CameraInfo, as `camera_calibration_parsers` writes it): image size, K,
plumb_bob D, R (identity: no rectification is applied here) and P = [K | 0], and for
the right camera of the pair P's fourth column ``-fx' * baseline`` of a rectified pair is
left out (the rig uses the raw images). camera_info has no pose; `cameras_from_camera_info`
takes each camera's pose from a `Cameras` it is given (the rig's, by default).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from protocol.cameras import CameraCalibration, Cameras

from .errors import CalibrationError

CAMERA_NAMES = ("left", "right")
DIGITS = 9


def camera_calibration(
    image_size: tuple[int, int], K: np.ndarray, dist: np.ndarray, T_base_camera: np.ndarray
) -> CameraCalibration:
    """A `CameraCalibration` from a result: (width, height) px, K, plumb_bob, the pose."""
    quaternion = Rotation.from_matrix(T_base_camera[:3, :3]).as_quat()
    return CameraCalibration(
        width=int(image_size[0]),
        height=int(image_size[1]),
        fx=float(K[0, 0]),
        fy=float(K[1, 1]),
        cx=float(K[0, 2]),
        cy=float(K[1, 2]),
        distortion=[float(v) for v in np.ravel(dist)[:5]],
        position_m=[float(v) for v in T_base_camera[:3, 3]],
        orientation_xyzw=[float(v) for v in quaternion],
    )


def _number(value: float) -> str:
    return repr(round(float(value), DIGITS))


def cameras_toml(cameras: Cameras, comment: str = "", section: str = "cameras") -> str:
    """The ``[cameras.left]`` and ``[cameras.right]`` tables as TOML text (``section``
    "backend.cameras": the backend's own belief, beside the rig's true cameras)."""
    lines = [f"# {line}" for line in comment.splitlines()]
    for name in CAMERA_NAMES:
        c: CameraCalibration = getattr(cameras, name)
        quaternion = Rotation.from_matrix(c.R_base_camera()).as_quat()
        lines += [
            f"[{section}.{name}]",
            f"width = {c.width}",
            f"height = {c.height}",
            f"fx = {_number(c.fx)}",
            f"fy = {_number(c.fy)}",
            f"cx = {_number(c.cx)}",
            f"cy = {_number(c.cy)}",
            f"distortion = [{', '.join(_number(v) for v in c.distortion)}]",
            f"position_m = [{', '.join(_number(v) for v in c.position_m)}]",
            f"orientation_xyzw = [{', '.join(_number(v) for v in quaternion)}]",
        ]
        if c.source is not None:
            lines.append(f"source = {json.dumps(c.source)}")
        lines.append("")
    return "\n".join(lines)


def camera_info(calibration: CameraCalibration, name: str) -> dict[str, Any]:
    """ROS camera_info of one camera as a mapping (YAML-ready)."""
    K = calibration.K()
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "image_width": calibration.width,
        "image_height": calibration.height,
        "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in K.ravel()]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {
            "rows": 1,
            "cols": 5,
            "data": [float(v) for v in calibration.distortion],
        },
        "rectification_matrix": {
            "rows": 3,
            "cols": 3,
            "data": [float(v) for v in np.eye(3).ravel()],
        },
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in P.ravel()]},
    }


def camera_info_yaml(calibration: CameraCalibration, name: str) -> str:
    return yaml.safe_dump(camera_info(calibration, name), sort_keys=False, default_flow_style=None)


def _matrix(info: Mapping[str, Any], key: str, rows: int, cols: int, where: str) -> np.ndarray:
    entry = info.get(key)
    if not isinstance(entry, Mapping) or "data" not in entry:
        raise CalibrationError(f"{where}: {key} must be a mapping with rows, cols and data")
    data = np.asarray(entry["data"], dtype=float)
    if data.size != rows * cols or not np.all(np.isfinite(data)):
        raise CalibrationError(f"{where}: {key} must hold {rows * cols} finite numbers")
    return data.reshape(rows, cols)


def read_camera_info(path: str | Path) -> dict[str, Any]:
    """The intrinsics of a camera_info YAML file: width, height, fx, fy, cx, cy,
    distortion (plumb_bob only; a missing k3 is 0), camera_name."""
    where = str(path)
    try:
        info = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise CalibrationError(f"{where}: cannot read camera_info ({exc})") from None
    if not isinstance(info, Mapping):
        raise CalibrationError(f"{where}: not a camera_info mapping")
    model = info.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise CalibrationError(
            f"{where}: distortion_model {model!r}; only plumb_bob (k1 k2 p1 p2 k3) is allowed"
        )
    K = _matrix(info, "camera_matrix", 3, 3, where)
    entry = info.get("distortion_coefficients") or {}
    distortion = [float(v) for v in (entry.get("data") or [])]
    if model == "rational_polynomial" and any(distortion[5:]):
        raise CalibrationError(f"{where}: rational_polynomial with k4..k6 is not plumb_bob")
    if len(distortion) not in (4, 5, 8):
        raise CalibrationError(f"{where}: distortion_coefficients must hold 5 numbers")
    distortion = [*distortion, 0.0][:5]
    try:
        width, height = int(info["image_width"]), int(info["image_height"])
    except (KeyError, TypeError, ValueError):
        raise CalibrationError(f"{where}: image_width and image_height must be integers") from None
    return {
        "camera_name": info.get("camera_name"),
        "width": width,
        "height": height,
        "fx": float(K[0, 0]),
        "fy": float(K[1, 1]),
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "distortion": distortion,
    }


def cameras_from_camera_info(left: str | Path, right: str | Path, poses: Cameras) -> Cameras:
    """`Cameras` with the intrinsics of two camera_info files and the poses of ``poses``."""
    out = {}
    for name, path in (("left", left), ("right", right)):
        pose = getattr(poses, name)
        intrinsics = read_camera_info(path)
        intrinsics.pop("camera_name")
        where = {"position_m": pose.position_m, "source": pose.source}
        if pose.orientation_xyzw is not None:
            where["orientation_xyzw"] = pose.orientation_xyzw
        else:
            where["look_at_m"] = pose.look_at_m
        try:
            out[name] = CameraCalibration(**intrinsics, **where)
        except ValueError as exc:
            raise CalibrationError(f"{path}: {exc}") from None
    return Cameras(**out)
