"""Synthetic scenes for the estimation tests: random cameras around a random object frame.

Everything here is built from first principles (numpy, scipy, cv2 through Camera.project)
and never from the estimator's own formulas, so the scenes are an independent oracle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from backend.vision import Camera, ImageTaps, Taps

WIDTH, HEIGHT = 640, 480
# A scene counts as well conditioned (the estimator must then succeed) with these margins
# over the estimator's default limits.
MIN_VIEW_ANGLE_DEG = 10.0
MIN_PLANE_ANGLE_DEG = 5.0
MIN_TAP_SEPARATION_PX = 5.0
MIN_AXIS_IMAGE_PX = 4.0  # 5 cm of an axis, in the image of at least one camera
EVIDENCE_STEP_M = 0.05
MIN_DEPTH_M = 0.1


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def aimed_rotation(
    rng: np.random.Generator, position: np.ndarray, target: np.ndarray
) -> np.ndarray:
    """R_base_camera with the optical axis (z) towards target and a random roll."""
    z = unit(target - position)
    x = unit(np.cross(rng.normal(size=3), z))
    return np.column_stack([x, np.cross(z, x), z])


def random_camera(rng: np.random.Generator, position: np.ndarray, target: np.ndarray) -> Camera:
    f = rng.uniform(450.0, 900.0)
    K = np.array(
        [
            [f * rng.uniform(0.98, 1.02), 0.0, WIDTH / 2 - 0.5 + rng.uniform(-10, 10)],
            [0.0, f * rng.uniform(0.98, 1.02), HEIGHT / 2 - 0.5 + rng.uniform(-10, 10)],
            [0.0, 0.0, 1.0],
        ]
    )
    dist = [rng.uniform(-0.12, 0.02), rng.uniform(-0.01, 0.03), *rng.uniform(-1e-3, 1e-3, 2), 0]
    return Camera.from_arrays(
        K, np.array(dist), aimed_rotation(rng, position, target), position, WIDTH, HEIGHT
    )


@dataclass
class Scene:
    left: Camera
    right: Camera
    origin: np.ndarray  # the object frame's origin, m (the T point)
    rotation: np.ndarray  # columns n_X, n_Y, n_Z
    lengths_m: tuple[float, float, float, float]  # |X - T| left, right; |Y - T| left, right

    def points(self, camera_index: int) -> np.ndarray:
        """The 3-D points tapped in one image: T, X, Y (X and Y may differ between images)."""
        a, b = self.lengths_m[camera_index], self.lengths_m[2 + camera_index]
        n_x, n_y = self.rotation[:, 0], self.rotation[:, 1]
        return np.array([self.origin, self.origin + a * n_x, self.origin + b * n_y])

    def taps(self) -> Taps:
        images = [
            ImageTaps(*(tuple(p) for p in camera.project(self.points(i)).tolist()))
            for i, camera in enumerate((self.left, self.right))
        ]
        return Taps(*images)


def random_scene(rng: np.random.Generator) -> Scene:
    """Cameras 0.8-2.5 m from the object, 10-100 deg apart as seen from it, aimed near it."""
    origin = rng.uniform([0.8, -0.6, -1.0], [1.8, 0.6, -0.2])
    u1 = unit(rng.normal(size=3))
    axis = unit(np.cross(u1, rng.normal(size=3)))
    angle = np.radians(rng.uniform(MIN_VIEW_ANGLE_DEG, 100.0))
    u2 = Rotation.from_rotvec(angle * axis).apply(u1)
    cameras = []
    for u in (u1, u2):
        position = origin + rng.uniform(0.8, 2.5) * u
        cameras.append(random_camera(rng, position, origin + rng.normal(scale=0.1, size=3)))
    rotation = Rotation.random(random_state=rng).as_matrix()
    lengths = tuple(rng.uniform(0.08, 0.3, 4))
    return Scene(cameras[0], cameras[1], origin, rotation, lengths)


def well_conditioned(scene: Scene, weak_axis: int | None = None) -> bool:
    """Whether the scene is clear of every degeneracy, with margins, by direct geometry.

    ``weak_axis`` (0 = X, 1 = Y): skip the plane-angle check of that axis.
    """
    cams = (scene.left, scene.right)
    for i, camera in enumerate(cams):
        points = scene.points(i)
        if np.any(camera.to_camera(points)[:, 2] < MIN_DEPTH_M):
            return False
        pixels = camera.project(points)
        if (
            np.any(pixels < 0)
            or np.any(pixels[:, 0] > WIDTH - 1)
            or np.any(pixels[:, 1] > HEIGHT - 1)
        ):
            return False
        if np.any(np.linalg.norm(pixels[1:] - pixels[0], axis=1) < MIN_TAP_SEPARATION_PX):
            return False
    for k in (0, 1):
        n = scene.rotation[:, k]
        m1, m2 = (np.cross(scene.origin - c.centre, n) for c in cams)
        plane = np.degrees(np.arctan2(np.linalg.norm(np.cross(m1, m2)), abs(m1 @ m2)))
        if plane < MIN_PLANE_ANGLE_DEG and k != weak_axis:
            return False
        if max(axis_image_px(c, scene.origin, n) for c in cams) < MIN_AXIS_IMAGE_PX:
            return False
    return True


def axis_image_px(camera: Camera, origin: np.ndarray, n: np.ndarray) -> float:
    """Image length of EVIDENCE_STEP_M of the axis n at origin, through cv2 projection."""
    ends = np.array([origin, origin + EVIDENCE_STEP_M * n])
    if np.any(camera.to_camera(ends)[:, 2] < MIN_DEPTH_M):
        return 0.0
    pixels = camera.project(ends)
    return float(np.linalg.norm(pixels[1] - pixels[0]))


def axis_errors_deg(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The angle between each estimated axis (column) and the true one, deg."""
    cross = np.linalg.norm(np.cross(estimated.T, truth.T), axis=1)
    return np.degrees(np.arctan2(cross, np.sum(estimated * truth, axis=0)))


def toward_camera_scene(
    left: Camera, right: Camera, pixel: tuple[float, float], tilt: float, depth_m: float
) -> Scene:
    """An approach axis pointing back at camera 1, tilted off its line of sight.

    T lies at ``depth_m`` on the ray through ``pixel`` of the left camera (undistorted
    normalised point p, |p| = r). In that camera's frame the axis is ``-(p, 1) + eps`` with
    eps orthogonal to (p, 1), eps_xy = tilt * p / r: for 0 < tilt < r its image moves away
    from the image centre (perspective) while its lateral component points towards it, the
    case where eq. 2 flips the sign.
    """
    p = left.undistort(np.array([pixel]))[0]
    r = np.linalg.norm(p)
    ray_c = np.array([p[0], p[1], 1.0])
    eps_xy = tilt * p / r
    eps_c = np.array([eps_xy[0], eps_xy[1], -eps_xy @ p])  # orthogonal to (p, 1)
    n_x = unit(left.R @ (-ray_c + eps_c))
    origin = left.centre + depth_m * left.R @ ray_c
    # Any normal axis orthogonal to n_X, not in the epipolar plane.
    n_y = unit(np.cross(n_x, right.centre - left.centre))
    rotation = np.column_stack([n_x, n_y, np.cross(n_x, n_y)])
    return Scene(left, right, origin, rotation, (0.3, 0.15, 0.1, 0.1))


def epipolar_normal(scene: Scene) -> np.ndarray:
    """The unit normal of the plane through both optical centres and the object origin."""
    return unit(np.cross(scene.left.centre - scene.origin, scene.right.centre - scene.origin))


def with_axis_in_epipolar_plane(scene: Scene, axis: int) -> Scene:
    """The scene with axis (0 = X, 1 = Y) turned into the epipolar plane of the origin,
    orthogonal to the other axis, which is kept."""
    other = scene.rotation[:, 1 - axis]
    weak = unit(np.cross(epipolar_normal(scene), other))
    n_x, n_y = (weak, other) if axis == 0 else (other, weak)
    rotation = np.column_stack([n_x, n_y, np.cross(n_x, n_y)])
    return Scene(scene.left, scene.right, scene.origin, rotation, scene.lengths_m)


WORK_AREA_M = ((1.1, -0.45, -1.2), (1.8, 0.45, -0.55))  # where the rig's cameras look
TAP_LENGTH_M = 0.2


def random_rig_scene(rng: np.random.Generator, left: Camera, right: Camera) -> Scene:
    """A uniformly random orientation at a random point of the work area the rig's
    cameras look at, X and Y tapped 0.2 m along the axes; drawn again until every tapped
    point lies in both images, in front of the cameras."""
    while True:
        origin = rng.uniform(*WORK_AREA_M)
        rotation = Rotation.random(random_state=rng).as_matrix()
        scene = Scene(left, right, origin, rotation, (TAP_LENGTH_M,) * 4)
        if in_both_images(scene):
            return scene


def in_both_images(scene: Scene) -> bool:
    for i, camera in enumerate((scene.left, scene.right)):
        points = scene.points(i)
        if np.any(camera.to_camera(points)[:, 2] < MIN_DEPTH_M):
            return False
        if not all(camera.in_image(tuple(p)) for p in camera.project(points)):
            return False
    return True
