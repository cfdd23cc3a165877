"""WebXR (y-up, -z forward, metres) <-> robot world (z-up, x forward).

WebXR ``local-floor`` has +y up and the user looking along -z. The robot world frame is
z-up with +x pointing away from the user (the robot base in front of the user):
``x_robot = -z_xr``, ``y_robot = -x_xr``, ``z_robot = y_xr``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from tactar.geometry._quat import matrix_to_quat, quat_to_matrix, wxyz_to_xyzw, xyzw_to_wxyz
from tactar.geometry._transform import Transform

R_ROBOT_FROM_XR = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Rotation taking WebXR axis coordinates to robot-world axis coordinates."""


def xr_pose_to_robot(position_xr: ArrayLike, quat_xyzw: ArrayLike) -> Transform:
    """A WebXR pose (position + x,y,z,w quaternion) as ``T_robot_obj``.

    The object's own axes are conjugated too (``T M T^-1``), so a controller pointing
    forward in XR (-z_xr) points along +x in the robot frame.
    """
    p = np.asarray(position_xr, dtype=np.float64)
    R_xr = quat_to_matrix(xyzw_to_wxyz(quat_xyzw))
    R = R_ROBOT_FROM_XR @ R_xr @ R_ROBOT_FROM_XR.T
    return Transform(position=R_ROBOT_FROM_XR @ p, quat_wxyz=matrix_to_quat(R))


def robot_pose_to_xr(T_robot_obj: Transform) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`xr_pose_to_robot`: (position_xr, quat_xyzw)."""
    R = R_ROBOT_FROM_XR.T @ T_robot_obj.rotation @ R_ROBOT_FROM_XR
    return R_ROBOT_FROM_XR.T @ T_robot_obj.position, wxyz_to_xyzw(matrix_to_quat(R))
