"""Camera model and touch-based 6-DOF pose estimation (paper Sec. 3.2, eqs. 1-6)."""

from .camera import Camera
from .checked import checked_pose
from .errors import DegenerateTaps
from .goal import goal_pose, offset_length
from .taps import EstimationConfig, ImageTaps, PoseEstimate, PoseUncertainty, Taps
from .touch import estimate_pose
from .uncertainty import checked_estimate, pose_uncertainty

__all__ = [
    "Camera",
    "DegenerateTaps",
    "EstimationConfig",
    "ImageTaps",
    "PoseEstimate",
    "PoseUncertainty",
    "Taps",
    "checked_estimate",
    "checked_pose",
    "estimate_pose",
    "goal_pose",
    "offset_length",
    "pose_uncertainty",
]
