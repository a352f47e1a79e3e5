"""What latched a fault in the backend: a stable code beside the operator's text.

The code is what ship systems and the fault suite match on (`GET /state` gives it as
``fault_code``, docs/api.md); the text, for people, may change wording between releases.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class FaultCode(enum.Enum):
    STALE_FEEDBACK = "stale_feedback"
    """Joint feedback stopped for longer than its DBC cycle time and the jitter budget."""
    CONTROLLER_LATCHED = "controller_latched"
    """The controller is in WATCHDOG, ESTOP or FAULT while the backend moved or held."""
    ENABLE_FAILED = "enable_failed"
    """Enable was asked and the controller did not reach ENABLED."""
    TRACKING_ERROR = "tracking_error"
    """The assisted motion fell further behind its reference than allowed."""
    INTERNAL = "internal"
    """A defect in the control cycle; the loop went on, the arm holds."""
    LOOP_GONE = "loop_gone"
    """The control loop process is not running (seen by the station)."""
    BUS_OFF = "bus_off"
    """The CAN controller went bus-off: nothing this node sends reaches the bus."""
    BUS_ERROR_PASSIVE = "bus_error_passive"
    """The CAN controller went error-passive: its error counters passed 127."""


@dataclass(frozen=True)
class Fault:
    code: FaultCode
    text: str

    def __str__(self) -> str:
        return self.text


def fault_fields(fault: Fault | None) -> dict[str, str | None]:
    """A latched fault as the API gives it: ``fault`` (the text) and ``fault_code``."""
    if fault is None:
        return {"fault": None, "fault_code": None}
    return {"fault": fault.text, "fault_code": fault.code.value}
