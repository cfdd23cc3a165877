"""SE(3) transforms. A ``Transform`` named ``T_a_b`` maps points in frame b to frame a."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tactar.geometry._quat import matrix_to_quat, quat_multiply, quat_normalize, quat_to_matrix


@dataclass(frozen=True)
class Transform:
    """Rigid transform: ``x_parent = R(quat_wxyz) @ x_child + position``.

    Attributes:
        position: (3,) translation in metres, expressed in the parent frame.
        quat_wxyz: (4,) unit quaternion, rotation to the parent from the child frame.
    """

    position: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    quat_wxyz: NDArray[np.float64] = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=np.float64).reshape(3)
        q = quat_normalize(np.asarray(self.quat_wxyz, dtype=np.float64).reshape(4))
        if not np.isfinite(p).all():
            raise ValueError(f"transform position must be finite, got {p}")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "quat_wxyz", q)

    @classmethod
    def identity(cls) -> Transform:
        return cls()

    @classmethod
    def from_matrix(cls, T: ArrayLike) -> Transform:
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"homogeneous transform must be 4x4, got {T.shape}")
        return cls(position=T[:3, 3], quat_wxyz=matrix_to_quat(T[:3, :3]))

    @classmethod
    def from_rotation(cls, R: ArrayLike, position: ArrayLike = (0.0, 0.0, 0.0)) -> Transform:
        return cls(position=np.asarray(position, dtype=np.float64), quat_wxyz=matrix_to_quat(R))

    @property
    def rotation(self) -> NDArray[np.float64]:
        """(3, 3) rotation matrix."""
        return quat_to_matrix(self.quat_wxyz)

    def as_matrix(self) -> NDArray[np.float64]:
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position
        return T

    def inverse(self) -> Transform:
        q_inv = self.quat_wxyz * np.array([1.0, -1.0, -1.0, -1.0])
        return Transform(position=-(quat_to_matrix(q_inv) @ self.position), quat_wxyz=q_inv)

    def __matmul__(self, other: Transform) -> Transform:
        return Transform(
            position=self.rotation @ other.position + self.position,
            quat_wxyz=quat_multiply(self.quat_wxyz, other.quat_wxyz),
        )

    def apply(self, points: ArrayLike) -> NDArray[np.float64]:
        """Map points (..., 3) from the child frame to the parent frame."""
        pts = np.asarray(points, dtype=np.float64)
        return pts @ self.rotation.T + self.position

    def apply_vector(self, vectors: ArrayLike) -> NDArray[np.float64]:
        """Rotate free vectors (..., 3) (no translation)."""
        return np.asarray(vectors, dtype=np.float64) @ self.rotation.T

    def to_dict(self) -> dict[str, list[float]]:
        return {"position": self.position.tolist(), "quaternion_wxyz": self.quat_wxyz.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, list[float]]) -> Transform:
        return cls(position=np.asarray(d["position"]), quat_wxyz=np.asarray(d["quaternion_wxyz"]))


def rotation_6d(R: ArrayLike) -> NDArray[np.float64]:
    """Continuous 6D rotation (first two columns, column-major), (..., 3, 3) -> (..., 6)."""
    R = np.asarray(R, dtype=np.float64)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rotation_from_6d(r6: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`rotation_6d` with Gram-Schmidt, (..., 6) -> (..., 3, 3)."""
    r6 = np.asarray(r6, dtype=np.float64)
    a1, a2 = r6[..., :3], r6[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)
