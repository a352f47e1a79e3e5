"""The collision model: the arm's solids (the URDF's collisions, and a held tool) against
each other and against a static scene, by coal's signed distances.

Which pairs are measured:

- every moving arm solid against every obstacle (the base is mounted on the ROV: it and
  the scene never move relative to each other, so base-to-scene is not a motion hazard);
- arm solid against arm solid, except the adjacent ones (`arm.adjacent_pairs`: a joint's
  two links meet at the joint), those rigidly joined (their distance never changes), and
  `EXCLUDED_BY_DESIGN`;
- a held solid against all of these but the solids that hold it (`GRIP_BODIES`).

Per query, the chain is walked once (`ArmKinematics.frames_3x4`), every pair gets a
lower bound from the broad phase (`broadphase.py`), and coal measures only pairs whose
bound does not already rule them out. A model is not thread-safe: it reuses coal's
request and result objects between calls.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import coal
import numpy as np

from backend.kinematics import ArmKinematics
from protocol.urdf import Robot, load_robot

from . import path, solids
from .arm import BASE_FRAME, ArmBody, adjacent_pairs, arm_bodies, jaw_joint
from .broadphase import BroadPhase
from .exemption import Exemption
from .results import PairDistance, PathVerdict
from .scene import Obstacle, PlacedObstacle, SceneSolid, scene_solid
from .sweep import ChainGeometry, sweep_radii

HELD_NAME = "tool"
EXEMPT_OVERLAP_M = 0.002
"""An exempt pair may touch, not overlap by more than this: less than the 3 mm the URDF's
collision solids add to what is drawn, so the drawn solids still do not meet."""
GRIP_BODIES = ("jaw_left_finger", "jaw_right_finger", "wrist_roll_link")
"""A held solid sits between the fingers against the roll flange: never measured
against these."""

# Arm pairs left out beyond the adjacent ones, and why. Decided by sampling postures
# within the joint limits (tests/backend/collision/test_pairs.py samples them): these two
# are in contact at many postures by construction, and only where a joint joins them;
# every other pair is apart at all but a few postures.
EXCLUDED_BY_DESIGN = {
    frozenset(("jaw_left_finger", "jaw_right_finger")): (
        "the fingers slide on one axis towards each other and meet only when the jaw "
        "closes, which is what a jaw is for (closed, their solids overlap by their margins)"
    ),
    frozenset(("upper_arm_link", "base_link")): (
        "the upper arm's root turns on the shoulder pitch axis 0.15 m from the azimuth "
        "axis, within reach of the square base's front corners: beyond about 40 deg of "
        "azimuth the root's solid meets a corner at every pitch. The rest of the upper "
        "arm cannot get near the base (pitch -30 .. 90 deg keeps it in front of the "
        "pitch axis), so the contact says nothing about a motion"
    ),
}


@dataclass(frozen=True, eq=False)
class _Pair:
    body: int
    other: int
    """A body index, or a scene solid index when `with_obstacle`."""
    with_obstacle: bool
    names: tuple[str, str]
    measure: coal.ComputeDistance
    fixed_placement: coal.Transform3s | None


@dataclass(eq=False)
class _Posture:
    """One posture: the chain's frames, the jaw, every pair's broad-phase bound, and its
    number (coal placements made for an earlier posture are stale)."""

    frames: np.ndarray
    jaw_m: float
    bounds: np.ndarray
    number: int


@dataclass(frozen=True)
class PairBounds:
    """Per pair (the order of `CollisionModel.pairs`): `values` are distances (m), exact
    where coal measured them, otherwise the broad phase's lower bound; `ignored` marks
    measured pairs an exemption sets aside at this posture."""

    values: np.ndarray
    ignored: np.ndarray


class CollisionModel:
    """Distances between the arm (at joint angles q, rad, and jaw travel, m per finger)
    and itself and a static scene of obstacles (`scene.Obstacle`, base frame)."""

    def __init__(
        self,
        obstacles: Iterable[Obstacle] = (),
        *,
        robot: Robot | None = None,
        kinematics: ArmKinematics | None = None,
    ) -> None:
        self._robot = robot if robot is not None else load_robot()
        self._kinematics = kinematics or ArmKinematics.from_urdf(self._robot)
        self._chain = ChainGeometry.of(self._kinematics)
        self._arm = arm_bodies(self._robot, self._kinematics)
        self._adjacent = adjacent_pairs(self._robot, self._arm) | set(EXCLUDED_BY_DESIGN)
        jaw = jaw_joint(self._robot)
        self._jaw_range = (jaw.lower, jaw.upper) if jaw is not None else (0.0, 0.0)
        self._held: ArmBody | None = None
        self._held_touching: frozenset[str] = frozenset()
        self._scene: dict[str, SceneSolid] = {}
        for obstacle in obstacles:
            self._add(scene_solid(obstacle))
        self._request = coal.DistanceRequest()
        self._request.enable_signed_distance = True
        self._result = coal.DistanceResult()
        self._postures = 0
        self._rebuild()

    # -- what is in the model ---------------------------------------------------------
    @property
    def kinematics(self) -> ArmKinematics:
        return self._kinematics

    @property
    def bodies(self) -> tuple[str, ...]:
        """The arm's solids (URDF collisions, then a held solid), by name."""
        return tuple(b.name for b in self._bodies)

    @property
    def obstacles(self) -> tuple[str, ...]:
        return tuple(self._scene)

    @property
    def held(self) -> str | None:
        """The held solid's name, or None."""
        return None if self._held is None else self._held.name

    @property
    def pairs(self) -> tuple[tuple[str, str], ...]:
        """Every measured pair as (body, other), obstacle pairs first."""
        return tuple(p.names for p in self._pairs)

    @property
    def sweep_weights(self) -> np.ndarray:
        """(pairs, n): per pair and joint, at most how far (m) the pair's solids move
        relative to each other per radian of that joint (`sweep.py`)."""
        return self._weights

    @property
    def travel_groups(self) -> tuple[np.ndarray, np.ndarray]:
        """(weights (groups, n), group of each pair (pairs,)): the distinct rows of
        `sweep_weights` (one per moving solid and joint range, far fewer than pairs)."""
        return self._groups

    @property
    def with_obstacle(self) -> np.ndarray:
        """(pairs,) True for the pairs of an arm solid and an obstacle."""
        return self._with_obstacle

    def body_poses(self, q: Sequence[float], jaw_m: float = 0.0) -> dict[str, np.ndarray]:
        """4x4 pose (base frame) of every arm solid at a posture."""
        frames = self._frames(q)
        poses = {}
        for body in self._bodies:
            frame = np.eye(4)
            frame[:3] = frames[body.frame]
            poses[body.name] = frame @ body.pose_in_frame(float(jaw_m))
        return poses

    # -- the scene and the held solid -------------------------------------------------
    def add_obstacle(self, obstacle: Obstacle) -> None:
        self._add(scene_solid(obstacle))
        self._rebuild()

    def remove_obstacle(self, name: str) -> None:
        if self._scene.pop(name, None) is None:
            raise KeyError(f"no obstacle {name!r} in the scene")
        self._rebuild()

    def attach(
        self,
        shape: str,
        size: Sequence[float],
        T_tcp_body: np.ndarray,
        *,
        name: str = HELD_NAME,
        touching: Iterable[str] = GRIP_BODIES,
    ) -> None:
        """Hold a solid (box, cylinder or sphere) at `T_tcp_body` (4x4 in the TCP frame):
        it moves with the TCP and counts against everything but `touching`. An obstacle
        of the same name leaves the scene: it is the object now held."""
        if self._held is not None:
            raise ValueError(f"already holding {self._held.name!r}: release it first")
        size = solids.check_size(shape, size, f"held solid {name!r}")
        if name in self.bodies:
            raise ValueError(f"{name!r} is an arm solid's name")
        pose = self._chain.tcp_in_last @ solids.rigid(T_tcp_body, f"held solid {name!r}")
        self._held = ArmBody(
            name,
            name,
            shape,
            size,
            self._kinematics.n,
            pose[:3, :3].copy(),
            pose[:3, 3].copy(),
            np.zeros(3),
            solids.geometry(shape, size),
        )
        self._held_touching = frozenset(touching)
        self._scene.pop(name, None)
        self._rebuild()

    def release(self, pose: np.ndarray) -> Obstacle:
        """Let go of the held solid: it stays in the scene as an obstacle at `pose` (4x4,
        base frame, centred on the solid). Returns that obstacle."""
        if self._held is None:
            raise ValueError("nothing is held")
        held, self._held = self._held, None
        obstacle = PlacedObstacle(held.name, held.shape, held.size, np.array(pose, dtype=float))
        self._add(scene_solid(obstacle))
        self._rebuild()
        return obstacle

    # -- queries ----------------------------------------------------------------------
    def clearance(
        self, q: Sequence[float], jaw_m: float = 0.0, exemption: Exemption | None = None
    ) -> PairDistance | None:
        """The nearest counted pair at a posture (None if no pair counts).

        Pairs are measured in the order of their lower bounds until the next bound
        exceeds the nearest distance found; every pair that may overlap (bound <= 0) is
        measured, so an overlap is never missed behind another.
        """
        posture = self._posture(q, jaw_m)
        bounds = posture.bounds
        best, best_distance = None, math.inf
        for _ in range(len(bounds)):
            p = int(bounds.argmin())
            bound = bounds[p].item()
            if bound > 0.0 and bound >= best_distance:
                break
            bounds[p] = math.inf  # measured: not again
            distance = self._distance(posture, p)
            if distance < best_distance and not self._set_aside(p, distance, exemption):
                best_distance, best = distance, self._found(p, distance)
        return best

    def pairs_within(
        self,
        q: Sequence[float],
        jaw_m: float,
        distance_m: float,
        exemption: Exemption | None = None,
    ) -> list[PairDistance]:
        """Every counted pair nearer than `distance_m` at a posture, nearest first."""
        posture = self._posture(q, jaw_m)
        found = []
        for p in np.flatnonzero(posture.bounds < distance_m).tolist():
            distance = self._distance(posture, p)
            if distance < distance_m and not self._set_aside(p, distance, exemption):
                found.append(self._found(p, distance))
        return sorted(found, key=lambda pair: pair.distance_m)

    def nearest_per_body(
        self,
        q: Sequence[float],
        jaw_m: float,
        distance_m: float,
        exemption: Exemption | None = None,
    ) -> dict[str, PairDistance]:
        """Each arm solid's nearest counted pair nearer than `distance_m`, seen from that
        solid (`body` is it; a pair of two arm solids counts for both)."""
        nearest: dict[str, PairDistance] = {}
        bodies = set(self.bodies)
        for pair in self.pairs_within(q, jaw_m, distance_m, exemption):
            views = [pair]
            if pair.other in bodies:
                views.append(
                    PairDistance(
                        pair.distance_m, pair.other, pair.body, pair.other_point, pair.body_point
                    )
                )
            for view in views:
                nearest.setdefault(view.body, view)  # nearest first: the first one stays
        return nearest

    def pair_bounds(
        self,
        q: Sequence[float],
        jaw_m: float,
        exact_below_m: float | np.ndarray,
        exemption: Exemption | None = None,
    ) -> PairBounds:
        """Every pair's distance or lower bound at a posture: coal measures the pairs
        whose bound is below `exact_below_m` (one for all, or per pair): what a path
        check steps with."""
        posture = self._posture(q, jaw_m)
        values = posture.bounds.copy()
        ignored = np.zeros(len(values), dtype=bool)
        for p in np.flatnonzero(values < exact_below_m).tolist():
            values[p] = self._distance(posture, p)
            ignored[p] = self._set_aside(p, values[p], exemption)
        return PairBounds(values, ignored)

    def check_path(
        self,
        q_rows: np.ndarray,
        times: np.ndarray,
        min_clearance_m: float,
        jaw_m: float = 0.0,
        *,
        self_clearance_m: float | None = None,
        exemption: Exemption | None = None,
        resolution_m: float | None = None,
    ) -> PathVerdict:
        """Whether the joint path (rows of q, rad, at `times`, s; straight in joint space
        between rows) keeps every counted obstacle pair at least `min_clearance_m` apart,
        and every pair of arm solids `self_clearance_m` (default: the same): see
        `path.check_path`, whose verdict is conservative by `resolution_m`."""
        return path.check_path(
            self,
            q_rows,
            times,
            min_clearance_m,
            jaw_m,
            self_clearance_m=self_clearance_m,
            exemption=exemption,
            resolution_m=path.RESOLUTION_M if resolution_m is None else resolution_m,
        )

    # -- internals --------------------------------------------------------------------
    def _add(self, solid: SceneSolid) -> None:
        taken = {b.name for b in self._arm} | set(self._scene)
        if self._held is not None:
            taken.add(self._held.name)
        if solid.name in taken:
            raise ValueError(f"the name {solid.name!r} is taken in the collision model")
        self._scene[solid.name] = solid

    def _checked_self_pair(self, a: ArmBody, b: ArmBody) -> bool:
        if frozenset((a.name, b.name)) in self._adjacent:
            return False
        if a.frame == b.frame and np.array_equal(a.jaw_direction, b.jaw_direction):
            return False  # rigidly joined (both on the base, say): their distance is fixed
        held = self._held
        return not (held is not None and held in (a, b) and {a.name, b.name} & self._held_touching)

    def _rebuild(self) -> None:
        """Pairs, broad phase and sweep bounds for the present bodies and scene."""
        bodies = [*self._arm, *([self._held] if self._held is not None else [])]
        scene = list(self._scene.values())
        obstacle_pairs = [
            (b, k)
            for b, body in enumerate(bodies)
            if body.frame != BASE_FRAME
            for k in range(len(scene))
        ]
        self_pairs = []
        for b, body in enumerate(bodies):
            for a in range(b):
                if self._checked_self_pair(bodies[a], body):
                    near, far = sorted((a, b), key=lambda k: bodies[k].frame)
                    self_pairs.append((near, far))
        self._bodies = bodies
        frames = self._kinematics.n + 2
        self._broad = BroadPhase(bodies, scene, obstacle_pairs, self_pairs, frames)
        self._pairs = [
            _Pair(
                b,
                k,
                True,
                (bodies[b].name, scene[k].name),
                coal.ComputeDistance(bodies[b].geometry, scene[k].geometry),
                scene[k].placement,
            )
            for b, k in obstacle_pairs
        ] + [
            _Pair(
                far,
                near,
                False,
                (bodies[far].name, bodies[near].name),
                coal.ComputeDistance(bodies[far].geometry, bodies[near].geometry),
                None,
            )
            for near, far in self_pairs
        ]
        self._frame_of = [b.frame for b in bodies]
        self._frame_placements = [coal.Transform3s() for _ in range(frames)]
        self._placements: list[coal.Transform3s | None] = [None] * len(bodies)
        self._placed = [0] * len(bodies)  # the posture number each placement is for
        self._frame_placed = [0] * frames
        self._in_frame = [(None, None)] * len(bodies)  # (jaw, coal placement in the frame)
        self._weights = self._sweep_weights(bodies, obstacle_pairs, self_pairs)
        self._weights.flags.writeable = False
        distinct, group = np.unique(self._weights, axis=0, return_inverse=True)
        self._groups = (distinct, group.reshape(-1))
        self._with_obstacle = np.array([p.with_obstacle for p in self._pairs], dtype=bool)

    def _sweep_weights(self, bodies, obstacle_pairs, self_pairs) -> np.ndarray:
        radii = []
        for body in bodies:
            centres, sphere_radii = solids.covering_spheres(body.shape, body.size)
            in_frame = [
                centres @ body.rotation.T + body.offset + jaw * body.jaw_direction
                for jaw in self._jaw_range
            ]
            radii.append(
                sweep_radii(
                    self._chain,
                    body.frame,
                    np.concatenate(in_frame),
                    np.concatenate([sphere_radii, sphere_radii]),
                )
            )
        weights = [radii[b] for b, _ in obstacle_pairs]
        for near, far in self_pairs:
            row = radii[far].copy()
            row[: bodies[near].frame] = 0.0  # joints moving both move them together
            weights.append(row)
        return np.array(weights).reshape(len(weights), self._kinematics.n)

    def _frames(self, q: Sequence[float]) -> np.ndarray:
        angles = q.tolist() if isinstance(q, np.ndarray) else [float(v) for v in q]
        if len(angles) != self._kinematics.n or not all(map(math.isfinite, angles)):
            raise ValueError(f"q must be {self._kinematics.n} finite joint angles, got {q!r}")
        return self._kinematics.frames_3x4(angles)

    def _posture(self, q: Sequence[float], jaw_m: float) -> _Posture:
        frames = self._frames(q)
        jaw_m = float(jaw_m)
        bounds = self._broad.lower_bounds(frames, jaw_m)
        self._postures += 1
        return _Posture(frames, jaw_m, bounds, self._postures)

    def _placement(self, posture: _Posture, body: int) -> coal.Transform3s:
        """The body's coal placement at the posture: its frame's, times its own in the
        frame (made again only when the jaw moved, for the fingers)."""
        if self._placed[body] == posture.number:
            return self._placements[body]
        k = self._frame_of[body]
        frame = self._frame_placements[k]
        if self._frame_placed[k] != posture.number:
            rows = posture.frames[k]
            frame.setTransform(rows[:, :3], rows[:, 3])
            self._frame_placed[k] = posture.number
        jaw, local = self._in_frame[body]
        if local is None or jaw != posture.jaw_m:
            local = solids.transform(self._bodies[body].pose_in_frame(posture.jaw_m))
            self._in_frame[body] = (posture.jaw_m, local)
        self._placements[body] = frame * local
        self._placed[body] = posture.number
        return self._placements[body]

    def _distance(self, posture: _Posture, p: int) -> float:
        """coal's signed distance of pair p; its nearest points stay in `_result`."""
        pair = self._pairs[p]
        other = pair.fixed_placement
        if other is None:
            other = self._placement(posture, pair.other)
        self._result.clear()
        body = self._placement(posture, pair.body)
        return pair.measure(body, other, self._request, self._result)

    def _set_aside(self, p: int, distance: float, exemption: Exemption | None) -> bool:
        """Whether the exemption ignores pair p as just measured (overlapping by more than
        `EXEMPT_OVERLAP_M` only where it says the solids may)."""
        pair = self._pairs[p]
        point = self._result.getNearestPoint2()
        overlapping = distance <= -EXEMPT_OVERLAP_M
        return (
            exemption is not None
            and pair.with_obstacle
            and exemption.ignores(pair.names[1], point, pair.names[0], overlapping)
        )

    def _found(self, p: int, distance: float) -> PairDistance:
        """Pair p as just measured."""
        result = self._result
        return PairDistance(
            distance, *self._pairs[p].names, result.getNearestPoint1(), result.getNearestPoint2()
        )
