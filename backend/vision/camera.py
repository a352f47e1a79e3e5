"""A calibrated camera: pixels <-> rays and points in the base frame (paper eq. 1).

Frames as in `protocol.cameras`: the base frame of the arm, the OpenCV optical camera frame
(z forward, x right, y down), pixel centres at integer coordinates so that the image covers
``[-0.5, width - 0.5] x [-0.5, height - 0.5]`` px.
"""

from __future__ import annotations

import cv2
import numpy as np

from protocol.cameras import CameraCalibration

# cv2.undistortPoints runs a fixed 5 iterations by default (~1e-7 residual in normalised
# coordinates at this rig's image corners); iterate to convergence instead.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


class Camera:
    """A pinhole camera with plumb_bob distortion, posed in the base frame.

    ``Camera(calibration)`` from the rig configuration, or `Camera.from_arrays`.

    ``centre`` (3,) m and ``R`` (3x3, base <- camera: columns are the camera axes in base
    coordinates) are the extrinsics; ``K`` (3x3, px) and ``dist`` (5,) the intrinsics.
    All arrays are read-only.
    """

    def __init__(self, calibration: CameraCalibration) -> None:
        """The camera described by one ``[cameras.*]`` section of the rig configuration."""
        self._setup(
            calibration.K(),
            calibration.dist(),
            calibration.R_base_camera(),
            calibration.t_base_camera(),
            calibration.width,
            calibration.height,
        )

    @classmethod
    def from_calibration(cls, calibration: CameraCalibration) -> Camera:
        """Same as ``Camera(calibration)``."""
        return cls(calibration)

    @classmethod
    def from_arrays(
        cls,
        K: np.ndarray,
        dist: np.ndarray,
        R: np.ndarray,
        centre: np.ndarray,
        width: int,
        height: int,
    ) -> Camera:
        """A camera from K (3x3, px), dist (5,), R (base <- camera), centre (3,) m and size."""
        camera = cls.__new__(cls)
        cls._setup(camera, K, dist, R, centre, width, height)
        return camera

    def _setup(
        self,
        K: np.ndarray,
        dist: np.ndarray,
        R: np.ndarray,
        centre: np.ndarray,
        width: int,
        height: int,
    ) -> None:
        self.K = _frozen(K)
        self.dist = _frozen(np.ravel(dist))
        self.R = _frozen(R)
        self.centre = _frozen(np.ravel(centre))
        self.width = int(width)
        self.height = int(height)
        if self.K.shape != (3, 3) or self.R.shape != (3, 3) or self.centre.shape != (3,):
            raise ValueError("K and R must be 3x3 and centre a 3-vector")
        if not np.allclose(self.R.T @ self.R, np.eye(3), atol=1e-9) or np.linalg.det(self.R) < 0:
            raise ValueError("R must be a rotation matrix (orthonormal, det +1)")
        # World -> camera transform in the form cv2.projectPoints takes.
        self._rvec = _frozen(cv2.Rodrigues(np.ascontiguousarray(self.R.T))[0].ravel())
        self._tvec = _frozen(-self.R.T @ self.centre)
        # Python-float copies for the estimator's per-tap arithmetic (NumPy costs more than
        # it saves on 3-vectors): R's rows, the centre, (fx, fy), and the intrinsics as one
        # comparable value (K's entries, dist).
        self.rows_R = tuple(tuple(row) for row in self.R.tolist())
        self.centre_xyz = tuple(self.centre.tolist())
        self.focal_px = (float(self.K[0, 0]), float(self.K[1, 1]))
        self.intrinsics = (tuple(self.K.ravel().tolist()), tuple(self.dist.tolist()))

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) px -> undistorted normalised coordinates (N, 2).

        ``[x, y]`` with ``[x, y, 1]`` the point on the camera frame's z = 1 plane (eq. 1
        after removing the lens distortion).
        """
        src = np.asarray(pixels, dtype=float).reshape(-1, 1, 2)
        return cv2.undistortPoints(src, self.K, self.dist, criteria=UNDISTORT_CRITERIA).reshape(
            -1, 2
        )

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit directions (N, 3) in the base frame of the rays through pixels (N, 2) (eq. 1)."""
        normalised = self.undistort(pixels)
        directions = np.hstack([normalised, np.ones((len(normalised), 1))]) @ self.R.T
        return directions / np.linalg.norm(directions, axis=1, keepdims=True)

    def ray(self, pixel: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """The ray through one pixel: (origin = optical centre, unit direction), base frame.

        Eq. 1: ``P = R Pc + P_C`` with ``Pc = [x, y, 1]`` the undistorted normalised point.
        """
        return self.centre.copy(), self.rays(np.reshape(pixel, (1, 2)))[0]

    def project(self, points_base: np.ndarray) -> np.ndarray:
        """Points (N, 3) m in the base frame -> distorted pixels (N, 2) px (cv2.projectPoints).

        Points behind the camera are projected too (mirrored); check `depth` first.
        """
        points = np.asarray(points_base, dtype=float).reshape(-1, 3)
        pixels, _ = cv2.projectPoints(points, self._rvec, self._tvec, self.K, self.dist)
        return pixels.reshape(-1, 2)

    def to_camera(self, points_base: np.ndarray) -> np.ndarray:
        """Points in the base frame (..., 3) -> the camera frame (..., 3), m."""
        return (np.asarray(points_base, dtype=float) - self.centre) @ self.R

    def depth(self, point_base: np.ndarray) -> float | np.ndarray:
        """z in the camera frame of a point (3,) or points (N, 3), m; <= 0 means behind."""
        return self.to_camera(point_base)[..., 2]

    def in_image(self, pixel: tuple[float, float]) -> bool:
        """Whether a pixel (u, v) lies within the image, ``[-0.5, width - 0.5]`` etc."""
        u, v = pixel
        return bool(-0.5 <= u <= self.width - 0.5 and -0.5 <= v <= self.height - 0.5)

    def projection_matrix(self) -> np.ndarray:
        """The 3x4 pinhole projection ``K [R^T | -R^T C]`` (undistorted pixels)."""
        return self.K @ np.column_stack([self.R.T, self._tvec])
