"""The jaw and the gripping tool: valve-driven linear actuators with end stops.

Each moves at its own constant rate while OPEN or CLOSE is commanded and holds where it
is otherwise. Closing stops early, BLOCKED, where something lies between the fingers
(`block_at`, set by the world model when it knows what the jaw closes on).
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.messages import ActuatorState, ValveCommand


@dataclass
class Actuator:
    opening: float
    maximum: float
    rate: float
    """Opening change per second while commanded."""
    command: ValveCommand = ValveCommand.STOP
    block_at: float | None = None
    failed: bool = False

    def step(self, dt: float) -> None:
        if self.failed or self.command == ValveCommand.STOP:
            return
        if self.command == ValveCommand.OPEN:
            self.opening = min(self.maximum, self.opening + self.rate * dt)
        else:
            floor = self.block_at if self.block_at is not None else 0.0
            if self.opening > floor:
                self.opening = max(floor, self.opening - self.rate * dt)

    @property
    def state(self) -> ActuatorState:
        blocked = self.block_at is not None and self.opening <= self.block_at
        if self.command == ValveCommand.OPEN and self.opening < self.maximum and not self.failed:
            return ActuatorState.OPENING
        if self.command == ValveCommand.CLOSE and not blocked and self.opening > 0:
            return ActuatorState.CLOSING if not self.failed else ActuatorState.STOPPED
        if self.opening >= self.maximum:
            return ActuatorState.OPEN
        if self.opening <= 0.0:
            return ActuatorState.CLOSED
        if blocked:
            return ActuatorState.BLOCKED
        return ActuatorState.STOPPED
