"""Inverse kinematics of the UW3 arm: weighted damped least squares (paper eqs. 7-10)."""

from .position import IkOutcome
from .wdls import IkResult, StepResult, WdlsConfig, WdlsSolver

__all__ = ["IkOutcome", "IkResult", "StepResult", "WdlsConfig", "WdlsSolver"]
