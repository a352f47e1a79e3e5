"""Contact between the arm, the tool and the scene, and the arm joint motions it stops.

The solids (`solids.py`, as the world draws them): the arm's links and the jaw's fingers,
the tool's parts (resting where it lies, or seized and moving with the TCP), and the
scene's ROV boxes, bucket floor and walls, cable segments and the seabed (a half-space).
Two of them are *touching* when coal's signed distance between them is at most the
contact tolerance (`CONTACT_TOLERANCE_M`), negative when they are inside each other.
Touching is a *contact* unless it is intended (`pairs.py` says which pairs are checked
and when their touching is meant); touching that was intended stays intended until the
two part, whatever the grasps do meanwhile (the fingers opening off a released handle,
the tool lifting off its bucket's floor).

A contact *blocks* the arm joint motions that would press it further: with coal's
witness points ``p_a``, ``p_b`` and normal ``n`` (from a to b), turning joint i changes
the distance at the rate ``g_i = n . (v_b(p_b) - v_a(p_a))``, ``v(p) = w_i x (p - o_i)``
for a solid the joint moves; a joint with ``g_i < 0`` may not turn positive, one with
``g_i > 0`` not negative (`ContactMonitor.stops`, the plant's contact stops). Moving apart
stays possible, so the arm can back out.

Cheap, since the emulator runs within a CPU budget: a pair is queried only when the
bound on how far its solids can have moved since its last query could have used up its
clearance (`clearance.py`); a joint that moves both solids of a pair does not count for
it (it moves them as one). A pair a rule of the grasp state excuses is not measured while
the rule holds, and again at once when it no longer does (whether the seized tool has
left its bucket is measured ten times a second). A still arm costs nothing; pairs far
apart are queried once in a long while, pairs near each other every step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import coal
import numpy as np

from protocol.urdf import Robot

from . import geometry as geo
from .clearance import Clearances
from .config import SceneConfig
from .pairs import TOOL_FINGER_PREFIX, Grips, Pairs
from .solids import ArmChain, Solid, arm_solids, scene_solids, tool_local_poses, tool_solids

CONTACT_TOLERANCE_M = 1e-3
"""Solids this close, or closer, touch."""
GRADIENT_EPS_M_PER_RAD = 1e-6
"""A joint that changes a contact's distance more slowly than this does not press it
(witness points carry rounding: a wrist rolling on its own axis must stay free)."""
LEAVING_CHECK_EVERY = 10
"""While the seized tool leaves its bucket, whether it has left is measured every this
many steps (25 pairs; a tenth of a second more excused costs nothing)."""
LEFT_BUCKET_M = 0.1
"""The seized tool has left its bucket once all of it is this far from all of the bucket:
the scripted operator's joint-by-joint lift swings it some 7 cm off the bucket and back
across a wall on its way out."""

__all__ = ["CONTACT_TOLERANCE_M", "Contact", "ContactMonitor", "Frozen", "Grips", "Nearness"]


@dataclass(frozen=True)
class Contact:
    """Two solids touching. ``distance_m``: coal's signed distance (negative: how deep
    they are inside each other); ``point_m``: midway between the witness points (base
    frame); ``blocks``: the arm joint motions it stops, e.g. "J2+" (joint 2 positive)."""

    bodies: tuple[str, str]
    distance_m: float
    point_m: tuple[float, float, float]
    blocks: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "bodies": list(self.bodies),
            "distance_mm": round(1000 * self.distance_m, 3),
            "point_m": [round(v, 6) for v in self.point_m],
            "blocks": list(self.blocks),
        }


@dataclass(frozen=True)
class Nearness:
    """How far apart two solids are (coal's signed distance), for the harness."""

    bodies: tuple[str, str]
    distance_m: float

    def to_dict(self) -> dict[str, Any]:
        return {"bodies": list(self.bodies), "distance_mm": round(1000 * self.distance_m, 3)}


@dataclass(frozen=True)
class Frozen:
    """What `ContactMonitor.nearest` needs of the last update, copied: taken under the
    world's lock, measured outside it, so the loop is not held up by a harness query."""

    inputs: tuple[float, ...]
    tool_pose: np.ndarray
    tool_local: dict[str, np.ndarray]
    pairs: np.ndarray
    """The pairs to measure: the arm's (or a held tool's) with anything, not touching
    on purpose."""


@dataclass(frozen=True)
class _Witness:
    distance_m: float
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray


class _Poses:
    """The solids' coal transforms for one update, each set once, when a query needs it:
    the monitor's own, or (for a query outside the world's lock) ``transforms`` of the
    caller's, with the scene's shared (they never change) and the tool's part poses from
    ``tool_part``."""

    def __init__(
        self,
        monitor: ContactMonitor,
        inputs: list[float],
        tool_pose: np.ndarray,
        transforms: list[coal.Transform3s] | None = None,
        tool_part: Callable[[str], np.ndarray] | None = None,
    ):
        self._monitor, self._inputs, self._tool_pose = monitor, inputs, tool_pose
        self._transforms = monitor.transforms if transforms is None else transforms
        self._tool_part = monitor.tool_part_pose if tool_part is None else tool_part
        self.frames: dict[str, np.ndarray] | None = None
        self._set: set[int] = set()

    def link_frames(self) -> dict[str, np.ndarray]:
        if self.frames is None:
            n = len(self._inputs) - 2
            self.frames = self._monitor.chain.frames(self._inputs[:n], self._inputs[n])
        return self.frames

    def transform(self, index: int) -> coal.Transform3s:
        transform = self._transforms[index]
        if index in self._set:
            return transform
        solid = self._monitor.solids[index]
        if solid.carrier == "scene":
            return transform  # set once: the scene never moves
        if solid.carrier == "arm":
            pose = self.link_frames()[solid.link] @ solid.local
        else:
            pose = self._tool_pose @ self._tool_part(solid.name)
        _set_transform(transform, pose)
        self._set.add(index)
        return transform


class ContactMonitor:
    """The contacts of the arm, the tool and the scene (see the module docstring), updated
    at the world's step with the arm's inputs, the tool's pose and the grasp state."""

    def __init__(
        self, scene: SceneConfig, robot: Robot, tolerance_m: float = CONTACT_TOLERANCE_M
    ) -> None:
        self.scene, self.tolerance_m = scene, tolerance_m
        self.chain = ArmChain(robot)
        self.solids: list[Solid] = [*arm_solids(robot), *tool_solids(scene), *scene_solids(scene)]
        self.transforms = [coal.Transform3s() for _ in self.solids]
        for solid, transform in zip(self.solids, self.transforms, strict=True):
            if solid.carrier == "scene":
                _set_transform(transform, solid.local)
        self._tool_local: dict[str, np.ndarray] = {}
        self._tool_local_at: float | None = None
        self._tool_opening = 1.0
        n_inputs = len(self.chain.inputs) + 1  # arm joints, finger travel, the tool opening
        self._arm_n = len(self.chain.arm)
        self._radii = np.zeros((len(self.solids), n_inputs))
        self._moves = np.zeros((len(self.solids), self._arm_n), dtype=bool)
        for k, solid in enumerate(self.solids):
            if solid.carrier == "arm":
                radii = self.chain.sweep_radii(solid.link, solid.reach_m, solid.corners)
                self._radii[k, :-1] = radii
                self._moves[k] = self.chain.moved_by(solid.link)
        self._tool = np.array([s.carrier == "tool" for s in self.solids])
        self._arm = np.array([s.carrier == "arm" for s in self.solids])
        gap = np.array([s.name.startswith(TOOL_FINGER_PREFIX) for s in self.solids])
        # A tool finger moves by half the gap's change: the stroke times the opening's.
        jaws = scene.tool.jaws
        self._radii[gap, -1] = (jaws.open_gap_mm - jaws.closed_gap_mm) / 2000
        fixed = [
            s.carrier == "scene" or (s.carrier == "arm" and not self._radii[k].any())
            for k, s in enumerate(self.solids)
        ]
        self.pairs = Pairs.of(self.solids, fixed, robot)
        self._a, self._b = self.pairs.a, self.pairs.b
        self._clear = Clearances(len(self.pairs), n_inputs, tolerance_m)
        self._clear.set_radii(self._relative_radii())
        self._excusing: dict[tuple[Grips, bool], np.ndarray] = {}
        self._request, self._result = coal.DistanceRequest(), coal.DistanceResult()
        self._tool_key: tuple | None = None
        self._tool_pose = np.eye(4)
        self._held = False
        self._leaving = False
        """Seized, and not yet clear of its bucket by `LEFT_BUCKET_M` since."""
        self._updates = 0
        self._contacts: dict[int, Contact] = {}
        self.forget()

    # -- what the world reads ---------------------------------------------------------------
    @property
    def contacts(self) -> list[Contact]:
        """The contacts now, in pair order."""
        return [self._contacts[p] for p in sorted(self._contacts)]

    @property
    def touching(self) -> frozenset[tuple[str, str]]:
        """Every judged pair within the tolerance now, contact or intended; not those a
        rule of the grasp state excuses, which are not measured meanwhile (for tests)."""
        names = [s.name for s in self.solids]
        touching = np.flatnonzero(self._touching & ~self._ruled).tolist()
        return frozenset((names[self._a[p]], names[self._b[p]]) for p in touching)

    @property
    def excused_now(self) -> frozenset[tuple[str, str]]:
        """The pairs a rule of the grasp state excuses now, unmeasured (for tests)."""
        names = [s.name for s in self.solids]
        ruled = np.flatnonzero(self._ruled).tolist()
        return frozenset((names[self._a[p]], names[self._b[p]]) for p in ruled)

    @property
    def pair_names(self) -> list[tuple[str, str]]:
        """Every pair the monitor checks, by solid name."""
        names = [s.name for s in self.solids]
        return [(names[a], names[b]) for a, b in zip(self._a, self._b, strict=True)]

    def stops(self) -> tuple[list[float], list[float]]:
        """Per arm joint, the lowest and highest angle (rad) the contacts let it reach:
        where a contact blocks a direction, the angle it is blocked at; else infinite."""
        return list(self._lower), list(self._upper)

    # -- the harness' question: how near is the arm to anything? ----------------------------
    def frozen(self) -> Frozen | None:
        """The state `nearest` measures (None before the first update)."""
        if self._last is None:
            return None
        moving = self._arm | (self._tool & self._held)
        pairs = np.flatnonzero((moving[self._a] | moving[self._b]) & ~self._excused)
        tool_local = {
            s.name: self.tool_part_pose(s.name) for s in self.solids if s.carrier == "tool"
        }
        return Frozen(tuple(self._last[0]), self._tool_pose.copy(), tool_local, pairs)

    def nearest(self, frozen: Frozen, count: int) -> list[Nearness]:
        """The ``count`` nearest of ``frozen``'s pairs, every one queried exactly (a few
        milliseconds: for the harness, never the loop's step)."""
        transforms = [
            shared if solid.carrier == "scene" else coal.Transform3s()
            for solid, shared in zip(self.solids, self.transforms, strict=True)
        ]
        poses = _Poses(
            self, list(frozen.inputs), frozen.tool_pose, transforms, frozen.tool_local.__getitem__
        )
        request, result = coal.DistanceRequest(), coal.DistanceResult()
        found = []
        for p in frozen.pairs.tolist():
            a, b = int(self._a[p]), int(self._b[p])
            result.clear()
            distance = coal.distance(
                self.solids[a].shape,
                poses.transform(a),
                self.solids[b].shape,
                poses.transform(b),
                request,
                result,
            )
            found.append(Nearness((self.solids[a].name, self.solids[b].name), float(distance)))
        return sorted(found, key=lambda near: near.distance_m)[:count]

    # -- the update -------------------------------------------------------------------------
    def forget(self) -> list[Contact]:
        """Drop every contact (they end) and every remembered distance; returns the ended."""
        ended = self.contacts
        n = len(self.pairs)
        self._clear.forget()
        self._touching = np.zeros(n, dtype=bool)
        self._ruled = np.zeros(n, dtype=bool)
        """Excused by a rule of the grasp state now: not measured meanwhile (whatever
        their distance, they are intended), taken as touching."""
        self._excused = np.zeros(n, dtype=bool)
        """Ruled, or touching since they were: intended until the two part, whatever
        happens to the grasp meanwhile."""
        self._counted = np.zeros(n, dtype=bool)
        """Contacts: a contact stays one until the two part, unless a grasp excuses it."""
        self._witness: dict[int, _Witness] = {}
        self._contacts = {}
        self._lower = [-np.inf] * self._arm_n
        self._upper = [np.inf] * self._arm_n
        self._last: tuple | None = None
        return ended

    def update(
        self,
        joint_positions: Sequence[float],
        jaw_m: float,
        tool_pose: np.ndarray,
        tool_in_tcp: np.ndarray | None,
        tool_opening: float,
        grips: Grips,
    ) -> tuple[list[Contact], list[Contact]]:
        """Judge the world at the arm joint angles (rad), finger travel (m), the tool's
        pose (4x4, base), its pose in the TCP frame while held (else None), its opening
        (0..1) and the grasp state; returns the contacts (begun, ended) since the last.
        The numbers are floats (the world's own; no conversion here, every step)."""
        inputs = [*joint_positions, jaw_m, tool_opening]
        key = (inputs, tool_pose.tobytes(), grips)
        last, self._last = self._last, key
        self._tool_pose = tool_pose
        if key == last:
            return [], []  # nothing moved, nothing changed
        self._follow_tool(tool_pose, tool_in_tcp, tool_opening)
        ruled = self._rule(grips)
        step = [0.0] * len(inputs) if last is None else _step(inputs, last[0])
        due = self._clear.due(step)
        self._updates += 1
        checking = self._leaving and self._updates % LEAVING_CHECK_EVERY == 0
        if not due.size and not checking and last is not None and grips == last[2]:
            return [], []  # whatever moved stayed clear of everything
        poses = _Poses(self, inputs, tool_pose)
        self._query(due, poses)
        if checking and self._clear_of_bucket(poses):
            self._leaving = False
            was = self._ruled
            ruled = self._rule(grips)
            self._query(np.flatnonzero(was & ~ruled), poses)  # judged again from now
        counted = self._judge(ruled)
        before = self._contacts
        axes = self.chain.joint_axes(poses.link_frames()) if counted else None
        self._contacts = {p: self._contact(p, axes) for p in counted}
        self._set_stops(inputs[: self._arm_n])
        began = [c for p, c in self._contacts.items() if p not in before]
        ended = [c for p, c in before.items() if p not in self._contacts]
        return began, ended

    def _follow_tool(self, pose: np.ndarray, tool_in_tcp: np.ndarray | None, opening: float):
        """The tool's solids where it is: the fingers at its opening (`tool_part_pose`);
        held, they ride the TCP (their sweep radii then the TCP's), resting, they stay. A
        new resting pose or a change of hold makes every tool pair's distance worthless."""
        self._tool_opening = opening
        held = tool_in_tcp is not None
        key = (held, tool_in_tcp.tobytes() if held else pose.tobytes())
        if key == self._tool_key:
            return
        self._tool_key = key
        self._leaving = held and (self._leaving or not self._held)
        self._held = held
        for k in np.flatnonzero(self._tool):
            solid = self.solids[k]
            if held:
                reach = float(np.linalg.norm(tool_in_tcp[:3, 3])) + solid.reach_m
                corners = geo.transform_points(tool_in_tcp, solid.corners)
                self._radii[k, :-1] = self.chain.sweep_radii("tcp", reach, corners)
                self._radii[k, -2] = 0.0  # the finger travel does not move a held tool
                self._moves[k] = self.chain.moved_by("tcp")
            else:
                self._radii[k, :-1] = 0.0
                self._moves[k] = False
        self._clear.set_radii(self._relative_radii())
        self._clear.forget(self.pairs.with_tool & ~self._ruled)  # the ruled stay unmeasured

    def tool_part_pose(self, name: str) -> np.ndarray:
        """A tool part's pose in the tool frame at the tool's opening now: worked out only
        when a query needs it (the opening changes every step the tool moves)."""
        if self._tool_local_at != self._tool_opening:
            self._tool_local = tool_local_poses(self.scene, self._tool_opening)
            self._tool_local_at = self._tool_opening
        return self._tool_local[name]

    def _relative_radii(self) -> np.ndarray:
        """Per pair and input, how fast the pair's distance can change: a joint that moves
        both solids (a common ancestor, or the TCP for a held tool and a link beyond that
        joint) moves them as one rigid body and leaves their distance alone."""
        radii = self._radii[self._a] + self._radii[self._b]
        both = self._moves[self._a] & self._moves[self._b]
        radii[:, : self._arm_n][both] = 0.0
        return radii

    def _query(self, due: np.ndarray, poses: _Poses) -> None:
        """The exact signed distance of every due pair, and what is left of its clearance."""
        result = self._result
        for p in due.tolist():
            distance = self._distance(p, poses)
            self._clear.measured(p, distance)
            touching = distance <= self.tolerance_m
            self._touching[p] = touching
            if touching:
                self._witness[p] = _Witness(
                    distance,
                    np.array(result.getNearestPoint1()),
                    np.array(result.getNearestPoint2()),
                    np.array(result.normal),
                )
            else:
                self._witness.pop(p, None)

    def _distance(self, pair: int, poses: _Poses) -> float:
        """Coal's signed distance of a pair now, m (its witnesses left in ``_result``)."""
        a, b = int(self._a[pair]), int(self._b[pair])
        self._result.clear()
        return coal.distance(
            self.solids[a].shape,
            poses.transform(a),
            self.solids[b].shape,
            poses.transform(b),
            self._request,
            self._result,
        )

    def _rule(self, grips: Grips) -> np.ndarray:
        """The pairs the grasp state excuses now (`Pairs.excused`): those it newly
        excuses are not measured until it no longer does; those it no longer excuses are
        measured again at once."""
        key = (grips, self._leaving)
        ruled = self._excusing.get(key)
        if ruled is None:
            ruled = self._excusing[key] = self.pairs.excused(grips, self._leaving)
        if ruled is not self._ruled:
            parked, released = ruled & ~self._ruled, self._ruled & ~ruled
            if parked.any():
                self._clear.park(parked)
            if released.any():
                self._clear.forget(released)
            self._ruled = ruled
        return ruled

    def _clear_of_bucket(self, poses: _Poses) -> bool:
        """Whether every part of the seized tool is `LEFT_BUCKET_M` from every part of the
        bucket (those pairs are not measured while it leaves: the rule excuses them)."""
        for p in np.flatnonzero(self.pairs.tool_bucket).tolist():
            if self._distance(p, poses) < LEFT_BUCKET_M:
                return False
        return True

    def _judge(self, ruled: np.ndarray) -> list[int]:
        """Sort the touching pairs into intended and contacts; returns the contacts'."""
        self._excused = ruled | (self._touching & self._excused)
        self._counted = self._touching & ~self._excused
        return np.flatnonzero(self._counted).tolist()

    def _contact(self, pair: int, axes: tuple[np.ndarray, np.ndarray] | None) -> Contact:
        a, b = int(self._a[pair]), int(self._b[pair])
        w = self._witness[pair]
        rates = self._distance_rates(a, b, w, axes)
        blocks = []
        for i, rate in enumerate(rates.tolist()):
            if rate < -GRADIENT_EPS_M_PER_RAD:
                blocks.append(f"J{i + 1}+")
            elif rate > GRADIENT_EPS_M_PER_RAD:
                blocks.append(f"J{i + 1}-")
        middle = (w.point_a + w.point_b) / 2
        return Contact(
            (self.solids[a].name, self.solids[b].name),
            float(w.distance_m),
            tuple(middle.tolist()),
            tuple(blocks),
        )

    def _distance_rates(
        self, a: int, b: int, w: _Witness, axes: tuple[np.ndarray, np.ndarray] | None
    ) -> np.ndarray:
        """d distance / d angle per arm joint (m/rad) at the witness points."""
        assert axes is not None
        directions, points = axes
        rate_b = np.cross(directions, w.point_b - points) @ w.normal
        rate_a = np.cross(directions, w.point_a - points) @ w.normal
        return np.where(self._moves[b], rate_b, 0.0) - np.where(self._moves[a], rate_a, 0.0)

    def _set_stops(self, angles: list[float]) -> None:
        self._lower = [-np.inf] * self._arm_n
        self._upper = [np.inf] * self._arm_n
        for contact in self._contacts.values():
            for block in contact.blocks:
                i = int(block[1:-1]) - 1
                if block.endswith("+"):
                    self._upper[i] = angles[i]
                else:
                    self._lower[i] = angles[i]


def _set_transform(transform: coal.Transform3s, pose: np.ndarray) -> None:
    transform.setTransform(np.ascontiguousarray(pose[:3, :3]), pose[:3, 3].copy())


def _step(inputs: list[float], before: list[float]) -> list[float]:
    return [abs(now - then) for now, then in zip(inputs, before, strict=True)]
