"""Rigid-body geometry shared by every subsystem.

Quaternions are ``[w, x, y, z]`` (MuJoCo, viser). The only place that speaks
``[x, y, z, w]`` (WebXR, three.js) is :func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`,
called at the wire boundary.
"""

from tactar.geometry._frames import (
    R_ROBOT_FROM_XR,
    robot_pose_to_xr,
    xr_pose_to_robot,
)
from tactar.geometry._quat import (
    matrix_to_quat,
    quat_angle,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_slerp,
    quat_to_matrix,
    quat_to_rotvec,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
)
from tactar.geometry._transform import Transform, rotation_6d, rotation_from_6d
from tactar.geometry._vector import cross3, vector_norm

__all__ = [
    "R_ROBOT_FROM_XR",
    "Transform",
    "cross3",
    "matrix_to_quat",
    "quat_angle",
    "quat_conjugate",
    "quat_from_axis_angle",
    "quat_from_rotvec",
    "quat_multiply",
    "quat_normalize",
    "quat_rotate",
    "quat_slerp",
    "quat_to_matrix",
    "quat_to_rotvec",
    "robot_pose_to_xr",
    "rotation_6d",
    "rotation_from_6d",
    "vector_norm",
    "wxyz_to_xyzw",
    "xr_pose_to_robot",
    "xyzw_to_wxyz",
]
