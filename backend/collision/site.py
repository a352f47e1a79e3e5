"""The arm in its site: the collision model of the configured site (`protocol.site`) with
the gripping tool where the backend believes it is, and the margins of
``[backend.collision]``.

The tool rests in its bucket until the operator says it is held (`hold`); from then on
it is part of the arm, a cylinder along the TCP's approach from the handle to the tool's
jaws (eq. 5 puts T_tool there); when the operator says it is no longer held (`put_down`)
it is left in the scene where the TCP put it.

What the arm is going for may come nearer than the margins, only near it (`Exemption`):
the tool's handle, which the jaw seizes; the planned grasp of an assisted motion; while
the tool is held, the seabed under the tool's jaws, where they close on the cable; and
the tool's own bucket, which holds it, for the tool alone.
Two models are kept, one for the control loop's guard and one for planning on the
caller's thread, as a model reuses its buffers between calls.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from backend.kinematics import ArmKinematics
from protocol.site import SiteConfig, static_solids, tool_rest_pose

from ..config import CollisionConfig
from .exemption import Exemption, Exemptions
from .model import GRIP_BODIES, HELD_NAME, CollisionModel
from .results import PairDistance, PathVerdict
from .scene import PlacedObstacle

# The held tool's frame in the TCP's: the handle at the TCP, the tool's z (from its jaws
# up to the handle) against the approach x, so the tool reaches T_tool ahead of the jaw.
STRETCH_STEP_S = 0.05  # a refused path's too-close stretch is found to this resolution
TOOL_IN_TCP = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


class SiteClearance:
    def __init__(
        self, site: SiteConfig, config: CollisionConfig, kinematics: ArmKinematics
    ) -> None:
        self.config = config
        self.kinematics = kinematics
        tool = site.tool
        self.tool_length_m = tool.length_mm / 1000 + tool.jaws.tip_beyond_m
        self.tool_size = (tool.body_radius_m, self.tool_length_m)
        rest = tool_rest_pose(site)
        self.handle_point = rest[:3, 3].copy()
        """Where the tool's handle is while it is not held (base frame, m)."""
        solids = static_solids(site)
        bucket = [s.name for s in solids if s.name.startswith("bucket")]
        depth, radius = site.bucket.inner_size_m[2], config.exempt_radius_mm / 1000
        tip = rest[:3, 3] - self.tool_length_m * rest[:3, 2]
        self._holster = Exemption.near(bucket, tip, depth + radius, [HELD_NAME], True)
        """The tool itself may touch its own bucket, which holds it (its envelope here is
        a plain cylinder, not its jaws' shape): within the bucket's depth (and the
        exemption radius) of where its jaws stand on the floor."""
        resting = PlacedObstacle(HELD_NAME, "cylinder", self.tool_size, rest @ self._body())
        obstacles = [*solids, resting]
        self.loop = CollisionModel(obstacles, kinematics=kinematics)
        self.planning = CollisionModel(obstacles, kinematics=kinematics)
        self.obstacles = frozenset(self.loop.obstacles)
        self.grasp: np.ndarray | None = None
        """The object the operator is going for (base frame, m): the last planned."""

    @property
    def holding(self) -> bool:
        return self.loop.held is not None

    def _body(self) -> np.ndarray:
        """The tool's solid in the tool frame: centred half way down from the handle."""
        body = np.eye(4)
        body[2, 3] = -self.tool_length_m / 2
        return body

    def _body_in_tcp(self) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, :3] = TOOL_IN_TCP
        return pose @ self._body()

    # -- the tool -----------------------------------------------------------------------
    def hold(self) -> None:
        """The tool is held: it moves with the TCP from now on."""
        if not self.holding:
            for model in (self.loop, self.planning):
                model.attach("cylinder", self.tool_size, self._body_in_tcp(), name=HELD_NAME)

    def put_down(self, q: Sequence[float]) -> None:
        """The tool is no longer held: it stays where the TCP is at joint angles ``q``."""
        if self.holding:
            tcp = self.kinematics.fk(np.asarray(q, dtype=float))
            pose = tcp @ self._body_in_tcp()
            for model in (self.loop, self.planning):
                model.release(pose)
            self.handle_point = tcp[:3, 3].copy()

    # -- exemptions ---------------------------------------------------------------------
    def exemption(self, q: Sequence[float] | None, grasp: np.ndarray | None = None) -> Exemptions:
        """What may come near at joint angles ``q`` (None: for a whole path), with the
        point the operator is going for (``grasp``, the target object's origin, base
        frame, m) if there is one."""
        radius = self.config.exempt_radius_mm / 1000
        zones = [self._holster]
        # Where a solid is only an envelope of what closes on something (the tool's plain
        # cylinder over its jaws, the jaw's fingers on the handle), it may also pass into
        # what it closes on; the emulator's world judges the real contact.
        tool = [HELD_NAME]
        if self.holding:
            if q is not None:  # the seabed under the tool's jaws, where they close
                tcp = self.kinematics.fk(np.asarray(q, dtype=float))
                tip = tcp[:3, 3] + self.tool_length_m * tcp[:3, 0]
                zones.append(Exemption.near("seabed", tip, radius, tool, True))
        else:  # the jaw closes on the handle
            zones.append(Exemption.near(HELD_NAME, self.handle_point, radius, GRIP_BODIES, True))
            zones.append(Exemption.near(HELD_NAME, self.handle_point, radius))
        if grasp is not None:  # the planned grasp: the object there, whatever it is
            zones.append(Exemption.near(self.obstacles, grasp, radius))
            if self.holding:
                zones.append(Exemption.near(self.obstacles, grasp, radius, tool, True))
        return Exemptions(tuple(zones))

    # -- queries ------------------------------------------------------------------------
    def pairs_near(self, q: np.ndarray, grasp: np.ndarray | None = None) -> list[PairDistance]:
        """Every counted pair within the slowdown distance at ``q`` (the loop's model)."""
        distance = self.config.slowdown_clearance_mm / 1000
        return self.loop.pairs_within(q, 0.0, distance, self.exemption(q, grasp))

    def margin_mm(self, other: str) -> float:
        """The margin a planned path keeps from ``other`` (a site solid or an arm solid)."""
        config = self.config
        return config.min_clearance_mm if other in self.obstacles else config.self_clearance_mm

    def too_close(
        self, q_rows: np.ndarray, times: np.ndarray, at_s: float, grasp: np.ndarray | None
    ) -> tuple[float, float, PairDistance | None]:
        """The span of a refused path's time (s) around ``at_s`` where it is nearer than
        the margins, measured every `STRETCH_STEP_S` of it (what the page draws red), and
        the pair that comes nearest there (None if none measured does). The check may stop
        a little before the margin is crossed (on a bound of the travel to its next
        sample): the span is then the first one after ``at_s``."""
        times = np.asarray(times, dtype=float)
        step = max(1, int(np.searchsorted(times, times[0] + STRETCH_STEP_S)))
        rows = [*range(0, len(times) - 1, step), len(times) - 1]  # the end too
        exemption = self.exemption(None, grasp)
        worst = [self._worst(q_rows[i], exemption) for i in rows]
        k = int(np.argmin(np.abs(times[rows] - at_s)))
        if worst[k] is None:  # the check stops on a bound, before the margin is crossed
            inside = [i for i, w in enumerate(worst) if w is not None]
            after = [i for i in inside if i >= k]
            k = after[0] if after else (inside[-1] if inside else k)
        lo = hi = k
        while lo > 0 and worst[lo - 1] is not None:
            lo -= 1
        while hi < len(rows) - 1 and worst[hi + 1] is not None:
            hi += 1
        found = [w for w in worst[lo : hi + 1] if w is not None]
        nearest = min(
            found, key=lambda p: p.distance_m - self.margin_mm(p.other) / 1000, default=None
        )
        return float(times[rows[lo]]), float(times[rows[hi]]), nearest

    def _worst(self, q: np.ndarray, exemption: Exemptions) -> PairDistance | None:
        """The pair furthest inside its margin at ``q``, if any is."""
        config = self.config
        reach = max(config.min_clearance_mm, config.self_clearance_mm) / 1000
        inside = [
            pair
            for pair in self.planning.pairs_within(q, 0.0, reach, exemption)
            if pair.distance_m * 1000 < self.margin_mm(pair.other)
        ]
        return min(
            inside, key=lambda p: p.distance_m * 1000 - self.margin_mm(p.other), default=None
        )

    def check_path(
        self, q_rows: np.ndarray, times: np.ndarray, grasp: np.ndarray | None
    ) -> PathVerdict:
        """Whether a planned joint path keeps the margins (the planning model)."""
        return self.planning.check_path(
            q_rows,
            times,
            self.config.min_clearance_mm / 1000,
            self_clearance_m=self.config.self_clearance_mm / 1000,
            exemption=self.exemption(None, grasp),
        )
