"""Unit quaternions in ``[w, x, y, z]`` order, vectorised over leading axes.

A single quaternion (shape (4,)) takes a scalar path in plain Python floats: the control
and simulation threads handle one pose at a time, where NumPy's per-call overhead (and its
BLAS calls, which release the interpreter lock) cost more than the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def _as_quat(q: ArrayLike) -> Array:
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternion must have 4 components (w, x, y, z), got shape {q.shape}")
    return q


def _single(q: ArrayLike) -> tuple[float, float, float, float] | None:
    """The four floats of a single (4,) quaternion, else None (batched input)."""
    if isinstance(q, np.ndarray) and q.shape == (4,):
        w, x, y, z = q.tolist()
        return float(w), float(x), float(y), float(z)
    return None


def quat_normalize(q: ArrayLike) -> Array:
    """Unit quaternion with a non-negative w (the canonical one of the pair ``q``, ``-q``)."""
    one = _single(q)
    if one is not None:
        w, x, y, z = one
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not (n >= 1e-12 and math.isfinite(n)):
            raise ValueError("cannot normalise a zero or non-finite quaternion")
        if w < 0.0:
            n = -n
        return np.array([w / n, x / n, y / n, z / n])
    q = _as_quat(q)
    norm: Array = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12) or not np.all(np.isfinite(norm)):
        raise ValueError("cannot normalise a zero or non-finite quaternion")
    q = q / norm
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_conjugate(q: ArrayLike) -> Array:
    q = _as_quat(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(q1: ArrayLike, q2: ArrayLike) -> Array:
    """Hamilton product ``q1 * q2`` (apply ``q2`` first, then ``q1``)."""
    one, two = _single(q1), _single(q2)
    if one is not None and two is not None:
        w1, x1, y1, z1 = one
        w2, x2, y2, z2 = two
        return np.array([
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ])
    a = _as_quat(q1)
    b = _as_quat(q2)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrix (..., 3, 3) of a (not necessarily unit) quaternion."""
    one = _single(q)
    if one is not None:
        w, x, y, z = one
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if n == 0.0:
            return np.full((3, 3), np.nan)
        w, x, y, z = w / n, x / n, y / n, z / n
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
    q = _as_quat(q)
    norm: Array = np.linalg.norm(q, axis=-1, keepdims=True)
    q = q / norm
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(R: ArrayLike) -> Array:
    """Quaternion (w >= 0) of a rotation matrix (..., 3, 3); robust near 180 degrees."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrix must be (..., 3, 3), got {R.shape}")
    flat = R.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        trace = m[0, 0] + m[1, 1] + m[2, 2]
        if trace > 0:
            s = 2.0 * np.sqrt(trace + 1.0)
            q = [
                0.25 * s,
                (m[2, 1] - m[1, 2]) / s,
                (m[0, 2] - m[2, 0]) / s,
                (m[1, 0] - m[0, 1]) / s,
            ]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q = [
                (m[2, 1] - m[1, 2]) / s,
                0.25 * s,
                (m[0, 1] + m[1, 0]) / s,
                (m[0, 2] + m[2, 0]) / s,
            ]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            q = [
                (m[0, 2] - m[2, 0]) / s,
                (m[0, 1] + m[1, 0]) / s,
                0.25 * s,
                (m[1, 2] + m[2, 1]) / s,
            ]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            q = [
                (m[1, 0] - m[0, 1]) / s,
                (m[0, 2] + m[2, 0]) / s,
                (m[1, 2] + m[2, 1]) / s,
                0.25 * s,
            ]
        out[i] = q
    return quat_normalize(out).reshape(*R.shape[:-2], 4)


def quat_from_axis_angle(axis: ArrayLike, angle_rad: ArrayLike) -> Array:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_from_rotvec(rotvec: ArrayLike) -> Array:
    """Quaternion of a rotation vector (axis * angle, rad)."""
    v = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a -> 1/2 as a -> 0
    scale = np.where(angle > 1e-9, np.sin(half) / np.maximum(angle, 1e-12), 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half), scale * v], axis=-1)


def quat_to_rotvec(q: ArrayLike) -> Array:
    """Rotation vector (axis * angle, angle in [0, pi]) of a quaternion."""
    q = quat_normalize(q)
    w = np.clip(q[..., :1], -1.0, 1.0)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    scale = np.where(s > 1e-9, angle / np.maximum(s, 1e-12), 2.0)
    return scale * xyz


def quat_rotate(q: ArrayLike, v: ArrayLike) -> Array:
    """Rotate vectors ``v`` (..., 3) by ``q``."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), np.asarray(v, dtype=np.float64))


def quat_angle(q1: ArrayLike, q2: ArrayLike) -> Array | np.float64:
    """Angle (rad, in [0, pi]) of the rotation taking ``q1`` to ``q2``."""
    one, two = _single(q1), _single(q2)
    if one is not None and two is not None:
        n1 = math.sqrt(sum(c * c for c in one))
        n2 = math.sqrt(sum(c * c for c in two))
        if n1 * n2 == 0.0:
            return np.float64(np.nan)
        dot = abs(sum(a * b for a, b in zip(one, two, strict=True))) / (n1 * n2)
        return np.float64(2.0 * math.acos(min(max(dot, 0.0), 1.0)))
    a = _as_quat(q1) / np.linalg.norm(q1, axis=-1, keepdims=True)
    b = _as_quat(q2) / np.linalg.norm(q2, axis=-1, keepdims=True)
    dot = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def quat_slerp(q1: ArrayLike, q2: ArrayLike, t: float) -> Array:
    """Spherical interpolation along the shorter arc; ``t`` in [0, 1]."""
    a = quat_normalize(q1)
    b = quat_normalize(q2)
    dot = float(np.sum(a * b))
    if dot < 0.0:
        b, dot = -b, -dot
    if dot > 0.9995:
        return quat_normalize(a + t * (b - a))
    theta = np.arccos(dot)
    return quat_normalize((np.sin((1 - t) * theta) * a + np.sin(t * theta) * b) / np.sin(theta))


def xyzw_to_wxyz(q_xyzw: ArrayLike) -> Array:
    """WebXR / three.js order -> tactar order. Call only at the wire boundary."""
    q = _as_quat(q_xyzw)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q_wxyz: ArrayLike) -> Array:
    """tactar order -> WebXR / three.js order. Call only at the wire boundary."""
    q = _as_quat(q_wxyz)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)
