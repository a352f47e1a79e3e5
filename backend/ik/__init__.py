"""Inverse kinematics of the UW3 arm: weighted damped least squares (paper eqs. 7-10)."""

from .wdls import IkResult, StepResult, WdlsConfig, WdlsSolver

__all__ = ["IkResult", "StepResult", "WdlsConfig", "WdlsSolver"]
