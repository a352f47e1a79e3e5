"""Collision distances of the arm: its URDF collision solids (and a held tool) against
each other and a static scene, the nearest pair at a posture, and whether a whole joint
path keeps a clearance (docs/collision.md)."""

from .exemption import Exemption, Exemptions
from .model import EXCLUDED_BY_DESIGN, GRIP_BODIES, HELD_NAME, CollisionModel, PairBounds
from .results import PairDistance, PathVerdict
from .scene import Obstacle, PlacedObstacle

__all__ = [
    "EXCLUDED_BY_DESIGN",
    "GRIP_BODIES",
    "HELD_NAME",
    "CollisionModel",
    "Exemption",
    "Exemptions",
    "Obstacle",
    "PairBounds",
    "PairDistance",
    "PathVerdict",
    "PlacedObstacle",
]
