"""bridge: the motion side of motion2avatar (rotations, motion readers and writers, IK).

Depends on numpy and torch only; never imports ``splat_cpu`` or ``avatar``.
"""

from bridge.formats import load_motion, save_motion
from bridge.humanml3d import features_to_joints
from bridge.ik import joints_to_smpl
from bridge.motion import Motion, MotionFormatError
from bridge.rotations import (
    axis_angle_to_matrix,
    axis_angle_to_quat,
    axis_angle_to_rot6d,
    matrix_to_axis_angle,
    matrix_to_quat,
    matrix_to_rot6d,
    quat_to_axis_angle,
    quat_to_matrix,
    rot6d_to_axis_angle,
    rot6d_to_matrix,
)

__all__ = [
    "Motion",
    "MotionFormatError",
    "load_motion",
    "save_motion",
    "joints_to_smpl",
    "features_to_joints",
    "axis_angle_to_matrix",
    "axis_angle_to_quat",
    "axis_angle_to_rot6d",
    "matrix_to_axis_angle",
    "matrix_to_quat",
    "matrix_to_rot6d",
    "quat_to_axis_angle",
    "quat_to_matrix",
    "rot6d_to_axis_angle",
    "rot6d_to_matrix",
]
