"""Kinematics of the UW3 arm: forward kinematics, the geometric Jacobian, rotation errors."""

from .chain import ArmKinematics, axis_angle_error

__all__ = ["ArmKinematics", "axis_angle_error"]
