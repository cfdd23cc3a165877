"""The 9-number pose of datasets and policies: position (m) then the 6D rotation.

The 6D rotation is the first two columns of the rotation matrix (continuous, unlike
quaternions and Euler angles; diffusion_policy's convention), see
:func:`tactar.geometry.rotation_6d`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tactar.geometry import Transform, matrix_to_quat, quat_to_matrix, rotation_6d, rotation_from_6d


def pose9(position: ArrayLike, quat_wxyz: ArrayLike) -> NDArray[np.float32]:
    """(..., 9) float32 poses from (..., 3) positions and (..., 4) quaternions."""
    p = np.asarray(position, dtype=np.float64)
    R = quat_to_matrix(np.asarray(quat_wxyz, dtype=np.float64))
    return np.concatenate([p, rotation_6d(R)], axis=-1).astype(np.float32)


def pose9_of(T: Transform) -> NDArray[np.float64]:
    """(9,) float64 pose of one transform."""
    return np.concatenate([T.position, rotation_6d(T.rotation)])


def transform_of(pose: ArrayLike) -> Transform:
    """The transform of one (9,) pose (its rotation re-orthonormalised)."""
    v = np.asarray(pose, dtype=np.float64).reshape(9)
    return Transform(position=v[:3].copy(), quat_wxyz=matrix_to_quat(rotation_from_6d(v[3:])))


def pose9_parts(pose: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(..., 3) positions and (..., 3, 3) rotation matrices of (..., 9) poses."""
    v = np.asarray(pose, dtype=np.float64)
    return v[..., :3], rotation_from_6d(v[..., 3:])


def pose9_from_parts(position: ArrayLike, R: ArrayLike) -> NDArray[np.float32]:
    """(..., 9) float32 poses from positions and rotation matrices."""
    return np.concatenate([np.asarray(position, dtype=np.float64), rotation_6d(R)],
                          axis=-1).astype(np.float32)
