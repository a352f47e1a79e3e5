"""Which pairs of solids the contact monitor checks, and when their touching is intended.

Never checked: two solids that never move (the scene; the arm's base, mounted on the
ROV), two parts of the tool, a link and its parent or grandparent, two links on the same
parent (the jaw's fingers slide on each other). The grandparent because the URDF's
primitives of the base and the upper arm overlap across the short shoulder towards the
ends of the azimuth's travel; no other two links meet within the joint limits (sampled
in the tests), so leaving those pairs out hides nothing. Everything else is checked, and
its touching is a contact unless `Pairs.excused` says the grasp state means it:

- the jaw's fingers and the tool, while the handle is between the closing fingers or
  held; the link the fingers ride on (the wrist roll) and the tool, while it is held;
- the tool's fingers and the cable or the seabed, while the cable is between them or
  gripped (the cable lies on the seabed: fingers reaching round it reach the sand);
- the tool and anything fixed, while the jaw does not hold it: nothing moves the tool
  then (it stands on its fingertips in its bucket, or lies where it was placed);
- the seized tool and its bucket, until the tool has left it (`ContactMonitor`'s
  `LEFT_BUCKET_M`): the arm cannot draw the tool out along its axis (its shoulder is at
  its limit before the fingertips clear the rim), so every way out brushes the walls.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from protocol.urdf import Robot

from .grasp import FINGER_LINKS
from .solids import Solid

TOOL_FINGER_PREFIX = "tool_finger"
CABLE_PREFIX = "cable_"
BUCKET_PREFIX = "bucket_"
SEABED = "seabed"


class Grips(NamedTuple):
    """What the world's grasp state says is held (see `World`). A named tuple: the world
    makes one every step and compares it with the last."""

    tool_held: bool = False
    """The jaw holds the tool: it moves with the TCP."""
    jaw_on_tool: bool = False
    """The handle is between the closing jaw's fingers, or held."""
    tool_on_cable: bool = False
    """The cable is between the tool's closing fingers, or gripped."""


@dataclass(frozen=True, eq=False)
class Pairs:
    """The checked pairs as solid indices (``a`` the arm's or the tool's, ``b`` after it
    in the monitor's solids: arm, tool, scene), and per pair the kinds that may be
    intended (boolean masks)."""

    a: np.ndarray
    b: np.ndarray
    finger_tool: np.ndarray
    holder_tool: np.ndarray
    tool_finger_ground: np.ndarray
    tool_fixed: np.ndarray
    tool_bucket: np.ndarray
    with_tool: np.ndarray
    """Either solid is the tool's."""

    @classmethod
    def of(cls, solids: list[Solid], fixed: list[bool], robot: Robot) -> Pairs:
        """The pairs of ``solids`` worth checking; ``fixed``: which never move."""
        parents = {j.child: j.parent for j in robot.joints}
        holders = {parents[link] for link in FINGER_LINKS}
        pairs, kinds = [], []
        for i, j in itertools.combinations(range(len(solids)), 2):
            a, b = solids[i], solids[j]
            if (fixed[i] and fixed[j]) or (a.carrier == b.carrier == "tool"):
                continue
            if a.carrier == b.carrier == "arm" and _neighbours(a.link, b.link, parents):
                continue
            tool_finger = a.name.startswith(TOOL_FINGER_PREFIX)
            kinds.append(
                (
                    a.link in FINGER_LINKS and b.carrier == "tool",
                    a.link in holders and b.carrier == "tool",
                    tool_finger and (b.name.startswith(CABLE_PREFIX) or b.name == SEABED),
                    (a.carrier == "tool" and fixed[j]) or (b.carrier == "tool" and fixed[i]),
                    a.carrier == "tool" and b.name.startswith(BUCKET_PREFIX),
                    "tool" in (a.carrier, b.carrier),
                )
            )
            pairs.append((i, j))
        index, masks = np.array(pairs, dtype=int), np.array(kinds, dtype=bool).T
        return cls(index[:, 0], index[:, 1], *masks)

    def __len__(self) -> int:
        return len(self.a)

    def excused(self, grips: Grips, leaving_bucket: bool) -> np.ndarray:
        """The pairs whose touching the grasp state means now (see the module docstring)."""
        excused = self.finger_tool & (grips.jaw_on_tool or grips.tool_held)
        excused |= self.holder_tool & grips.tool_held
        excused |= self.tool_finger_ground & grips.tool_on_cable
        if not grips.tool_held:
            excused |= self.tool_fixed
        if leaving_bucket:
            excused |= self.tool_bucket
        return excused


def _neighbours(a: str | None, b: str | None, parents: dict[str, str]) -> bool:
    """The same link, one up or two up the chain from the other, or two on one parent."""
    up_a, up_b = _up(a, parents), _up(b, parents)
    siblings = bool(up_a) and up_a[:1] == up_b[:1]
    return a == b or b in up_a or a in up_b or siblings


def _up(link: str | None, parents: dict[str, str]) -> list[str]:
    """The link's parent and grandparent, as far as they exist."""
    chain = []
    while link in parents and len(chain) < 2:
        link = parents[link]
        chain.append(link)
    return chain
