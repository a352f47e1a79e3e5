"""A brute-force clearance, independent of coal and of the collision model's placement:
link poses from the URDF reader's own forward kinematics (`protocol.urdf.link_poses`),
densely sampled solid surfaces, and exact point-to-solid distances (tests/solid_oracles).

Each pair's distance is the smallest over one solid's surface samples of the exact
distance to the other solid (both ways for two arm solids; a half-space's is the lowest
sample's height, so it goes negative below). A sampled distance is never below the true
one, and, every surface point being within the covering radius of a sample, never more
than that radius above it: the oracle's resolution. Overlapping solids read 0 (or the
depth below a half-space), where coal gives the negative penetration depth.

A coarse pass over every pair first (the arm solids against each other by cKDTree over
sample pairs) picks the pairs that can be the nearest; only those are sampled finely.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from protocol.urdf import Robot, link_poses, origin_matrix

from ...solid_oracles import distance_to, surface_points, to_base, to_frame

COARSE_SPACING_M = 0.03
FINE_SPACING_M = 0.004


@dataclass(frozen=True)
class Solid:
    name: str
    shape: str
    size: tuple
    coarse: np.ndarray
    fine: np.ndarray
    reach: float
    """The largest distance of the solid's points from its centre (a corner, a rim:
    sampled exactly)."""


def _solid(name, shape, size) -> Solid:
    fine = surface_points(shape, size, FINE_SPACING_M)[0]
    coarse = surface_points(shape, size, COARSE_SPACING_M)[0]
    return Solid(name, shape, tuple(size), coarse, fine, float(np.linalg.norm(fine, axis=1).max()))


class BruteForce:
    """Clearance of the arm's collision solids (and a held solid) from each other and
    from obstacles (anything with name, shape, size, pose; a plane is a half-space)."""

    def __init__(self, robot: Robot, obstacles, held=None) -> None:
        self.robot = robot
        self.arm_names = [j.name for j in robot.arm_joints]
        self.bodies = {c.link: (c.link, origin_matrix(c.origin)) for c in robot.collisions}
        self.solids = {c.link: _solid(c.link, c.shape, c.size) for c in robot.collisions}
        if held is not None:  # (name, shape, size, T_tcp_body)
            name, shape, size, placement = held
            self.bodies[name] = ("tcp", np.asarray(placement, dtype=float))
            self.solids[name] = _solid(name, shape, size)
        self.obstacles = {o.name: o for o in obstacles}

    @property
    def resolution_m(self) -> float:
        return FINE_SPACING_M

    def poses(self, q, jaw_m: float) -> dict[str, np.ndarray]:
        links = link_poses(self.robot, {**dict(zip(self.arm_names, q, strict=True)), "jaw": jaw_m})
        return {name: links[link] @ at for name, (link, at) in self.bodies.items()}

    def pair_distance(self, body: str, other: str, poses) -> float:
        """One pair's distance from the fine samples (see the module docstring)."""
        sa = self.solids[body]
        pa = to_base(poses[body], sa.fine)
        if other in self.obstacles:
            return float(self._point_distances(pa, self.obstacles[other]).min())
        sb = self.solids[other]
        pb = to_base(poses[other], sb.fine)
        ab = distance_to(sb.shape, sb.size, to_frame(poses[other], pa)).min()
        ba = distance_to(sa.shape, sa.size, to_frame(poses[body], pb)).min()
        return float(min(ab, ba))

    def _coarse(self, pairs, poses) -> np.ndarray:
        """Every pair's coarse distance: all solids' coarse samples against each obstacle
        at once, and a k-d tree per arm solid for the pairs of two."""
        names = list(self.solids)
        clouds = [to_base(poses[n], self.solids[n].coarse) for n in names]
        starts = np.cumsum([0] + [len(c) for c in clouds[:-1]])
        points = np.concatenate(clouds)
        row = {n: k for k, n in enumerate(names)}
        to_obstacle = {
            name: np.minimum.reduceat(self._point_distances(points, obstacle), starts)
            for name, obstacle in self.obstacles.items()
        }
        values = np.array(
            [to_obstacle[o][row[b]] if o in to_obstacle else np.inf for b, o in pairs]
        )
        # Two arm solids whose bounding spheres are further apart than the nearest
        # obstacle pair (plus the fine radius) cannot hold the nearest pair: skipped.
        enough = values.min() + FINE_SPACING_M
        trees = {}
        for k, (body, other) in enumerate(pairs):
            if other in to_obstacle:
                continue
            gap = np.linalg.norm(poses[body][:3, 3] - poses[other][:3, 3])
            if gap - self.solids[body].reach - self.solids[other].reach > enough:
                continue
            if other not in trees:
                trees[other] = cKDTree(clouds[row[other]])
            values[k] = trees[other].query(clouds[row[body]])[0].min()
        return values

    def _point_distances(self, points, obstacle) -> np.ndarray:
        if obstacle.shape == "plane":
            normal = obstacle.pose[:3, 2]
            return points @ normal - normal @ obstacle.pose[:3, 3]
        return distance_to(
            obstacle.shape, obstacle.size, to_frame(np.asarray(obstacle.pose), points)
        )

    def clearance(self, q, jaw_m: float, pairs) -> tuple[float, tuple[str, str]]:
        """(the smallest pair distance, that pair) over `pairs` (body, other)."""
        poses = self.poses(q, jaw_m)
        coarse = self._coarse(pairs, poses)
        # A coarse value is at most 2 coarse covering radii above the true distance, a
        # fine one at most one fine radius: no pair left out can be the nearest.
        best = coarse.min()
        candidates = np.flatnonzero(coarse - 2 * COARSE_SPACING_M <= best + FINE_SPACING_M)
        fine = [(self.pair_distance(*pairs[k], poses), pairs[k]) for k in candidates]
        return min(fine)
