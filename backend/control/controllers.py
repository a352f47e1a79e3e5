"""The controllers the supervisor chooses from. Each turns the arm state into a joint
velocity demand every cycle (`update`); none of them talks to the bus.

- `HoldController`: the external P loop on a fixed reference, `v = Kp (q_hold - q)`,
  captured once the arm has come to rest, so a stop never pulls the arm back.
- `TeleopController`: the operator's joint velocities, each valid for a deadman window.
- `AssistController`: the planned path sampled every cycle, closed-loop WDLS IK giving
  the joint reference, and `v = qdot_ref + Kp (q_ref - q)` (paper Sec. 4, Fig. 10).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from backend.ik import WdlsSolver
from backend.kinematics import ArmKinematics, axis_angle_error
from backend.planning import CartesianQuintic
from protocol.messages import N_JOINTS, ValveCommand

from .hardware import ArmState

REST_SPEED_RAD_S = 1e-3  # below this on every joint the arm counts as at rest


@dataclass(frozen=True)
class Demand:
    velocities: np.ndarray
    jaw: ValveCommand = ValveCommand.STOP
    tool: ValveCommand = ValveCommand.STOP

    @classmethod
    def zero(cls) -> Demand:
        return cls(np.zeros(N_JOINTS))


@dataclass
class HoldController:
    gain: np.ndarray
    target: np.ndarray | None = None

    def reset(self, target: np.ndarray | None = None) -> None:
        """Hold ``target``; without one, hold wherever the arm comes to rest."""
        self.target = None if target is None else np.array(target, dtype=float)

    def update(self, state: ArmState, now: float, period: float) -> Demand:
        if self.target is None:
            if np.all(np.abs(state.qdot) < REST_SPEED_RAD_S):
                self.target = state.q.copy()
            return Demand.zero()
        return Demand(self.gain * (self.target - state.q))


@dataclass
class TeleopController:
    deadman_s: float
    _demand: Demand = field(default_factory=Demand.zero)
    _expires: float = float("-inf")

    def command(self, demand: Demand, now: float) -> None:
        self._demand, self._expires = demand, now + self.deadman_s

    def clear(self) -> None:
        self._demand, self._expires = Demand.zero(), float("-inf")

    @property
    def active(self) -> bool:
        return (
            bool(self._demand.velocities.any())
            or self._demand.jaw != ValveCommand.STOP
            or (self._demand.tool != ValveCommand.STOP)
        )

    def update(self, state: ArmState, now: float, period: float) -> Demand:
        if now > self._expires:
            self.clear()
        return self._demand


@dataclass(frozen=True)
class AssistResult:
    """How an assisted motion ended, from the measured joint angles."""

    position_error_m: float
    rotation_error_rad: float
    max_tracking_error_m: float
    reached: bool = False
    """Within the goal tolerance (judged by the supervisor)."""


@dataclass
class AssistController:
    """Follows one planned path; `done` once it has held the goal for ``settle_s``."""

    path: CartesianQuintic
    solver: WdlsSolver
    kinematics: ArmKinematics
    gain: np.ndarray
    q_ref: np.ndarray
    settle_s: float
    started: float
    qdot_ref: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    max_tracking_error_m: float = 0.0
    tracking_error_m: float = 0.0

    def progress(self, now: float) -> float:
        return min(1.0, max(0.0, (now - self.started) / self.path.duration))

    def done(self, now: float) -> bool:
        return now - self.started >= self.path.duration + self.settle_s

    def result(self, state: ArmState) -> AssistResult:
        tcp, goal = self.kinematics.fk(state.q), self.path.goal
        rotation = axis_angle_error(goal[:3, :3], tcp[:3, :3])
        return AssistResult(
            float(np.linalg.norm(tcp[:3, 3] - goal[:3, 3])),
            float(np.linalg.norm(rotation)),
            self.max_tracking_error_m,
        )

    def update(self, state: ArmState, now: float, period: float) -> Demand:
        sample = self.path.sample(now - self.started)
        step = self.solver.step(self.q_ref, sample.pose, sample.twist, self.qdot_ref)
        self.qdot_ref = step.qdot
        self.q_ref = self.q_ref + step.qdot * period
        tcp = self.kinematics.fk(state.q)
        self.tracking_error_m = float(np.linalg.norm(tcp[:3, 3] - sample.pose[:3, 3]))
        self.max_tracking_error_m = max(self.max_tracking_error_m, self.tracking_error_m)
        return Demand(self.qdot_ref + self.gain * (self.q_ref - state.q))
