"""How far arm solids are from a site solid at given joint angles, by brute force: points
sampled on the URDF's collision solids (placed by the kinematics), and exact distances
to the site solid (`tests.solid_oracles`). Nothing here uses coal or the collision model
that guards the motions being judged."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from protocol.site import SiteConfig, static_solids
from protocol.urdf import link_poses, load_robot, origin_matrix
from tests.solid_oracles import distance_to, surface_points, to_base, to_frame

SAMPLING_M = 0.004  # the surface sampling: an upper bound within this of the truth


def solid_poses(q: np.ndarray) -> dict[str, np.ndarray]:
    """Each link's collision solid pose (base frame) at joint angles ``q``, jaw closed,
    from the URDF's own generic walk (`protocol.urdf.link_poses`)."""
    robot = load_robot()
    positions = {j.name: float(v) for j, v in zip(robot.arm_joints, q, strict=True)}
    links = link_poses(robot, positions)
    return {c.link: links[c.link] @ origin_matrix(c.origin) for c in robot.collisions}


def distance_mm(q: np.ndarray, links: Iterable[str], solid_name: str) -> float:
    """The smallest distance (mm) of the ``links``' solids from the site solid named
    ``solid_name`` (a box), sampled."""
    site_solid = next(s for s in static_solids(SiteConfig()) if s.name == solid_name)
    solids = {c.link: c for c in load_robot().collisions}
    poses = solid_poses(q)
    nearest = np.inf
    for link in links:
        solid = solids[link]
        points, _ = surface_points(solid.shape, solid.size, SAMPLING_M)
        local = to_frame(site_solid.pose, to_base(poses[link], points))
        nearest = min(nearest, float(distance_to(site_solid.shape, site_solid.size, local).min()))
    return 1000 * nearest
