"""Eqs. 5-6: the offset and the goal, by hand."""

import numpy as np
import pytest

from backend.vision import PoseEstimate, goal_pose, offset_length

EXACT = 1e-12
# Object frame turned 90 deg about base z: approach n_X = base +y.
ROTATION = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
T_STAR = np.array([1.0, 2.0, 3.0])


def estimate() -> PoseEstimate:
    return PoseEstimate(T_STAR, ROTATION, 0.0, 0.5, 0.4, "x", False, False)


def test_eq6_backs_off_along_the_approach_axis():
    goal = goal_pose(estimate(), 0.15)
    np.testing.assert_allclose(goal[:3, 3], [1.0, 1.85, 3.0], atol=EXACT)
    np.testing.assert_array_equal(goal[:3, :3], ROTATION)
    np.testing.assert_array_equal(goal[3], [0, 0, 0, 1])


def test_eq6_with_zero_offset_is_the_object_pose():
    np.testing.assert_array_equal(goal_pose(estimate(), 0.0), estimate().pose)


def test_eq5_offset_length():
    assert offset_length(0.15, 0.2, holding_tool=False) == pytest.approx(0.15)
    assert offset_length(0.15, 0.2, holding_tool=True) == pytest.approx(0.35)


def test_negative_lengths_are_refused():
    with pytest.raises(ValueError, match="t_o_m must be a finite length >= 0 m"):
        offset_length(-0.1, 0.2, True)
    with pytest.raises(ValueError, match="offset_m"):
        goal_pose(estimate(), float("nan"))
