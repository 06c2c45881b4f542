"""Rotations, poses, error metrics and averaging (numpy and torch, batched)."""

from relformer_ros.geometry.averaging import (
    RayIntersection,
    chordal_mean_rotation,
    intersect_rays,
    robust_mean_position,
    robust_mean_rotation,
)
from relformer_ros.geometry.errors import (
    position_error,
    rotation_error_deg,
    translation_direction_error_deg,
)
from relformer_ros.geometry.poses import (
    apply_relative_pose,
    compose,
    invert,
    make_pose,
    pose_from_quat_translation,
    pose_rotation,
    pose_to_quat_translation,
    pose_translation,
    relative_pose,
)
from relformer_ros.geometry.rotations import (
    axis_angle_to_matrix,
    is_rotation_matrix,
    matrix_to_axis_angle,
    matrix_to_quat,
    matrix_to_rot6d,
    matrix_to_rot9d,
    project_to_so3,
    quat_normalize,
    quat_to_matrix,
    rot6d_to_matrix,
    rot9d_to_matrix,
)

__all__ = [
    "RayIntersection",
    "apply_relative_pose",
    "axis_angle_to_matrix",
    "chordal_mean_rotation",
    "compose",
    "intersect_rays",
    "invert",
    "is_rotation_matrix",
    "make_pose",
    "matrix_to_axis_angle",
    "matrix_to_quat",
    "matrix_to_rot6d",
    "matrix_to_rot9d",
    "pose_from_quat_translation",
    "pose_rotation",
    "pose_to_quat_translation",
    "pose_translation",
    "position_error",
    "project_to_so3",
    "quat_normalize",
    "quat_to_matrix",
    "relative_pose",
    "robust_mean_position",
    "robust_mean_rotation",
    "rot6d_to_matrix",
    "rot9d_to_matrix",
    "rotation_error_deg",
    "translation_direction_error_deg",
]
