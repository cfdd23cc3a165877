"""Small-vector helpers that keep the interpreter lock.

``np.linalg.norm(v)`` and ``v.dot(w)`` call BLAS and release the interpreter lock even for
three numbers; in a server where several threads run Python, every release is followed
by a wait to get the lock back (measured: 0.6 us alone, 70 us next to one busy thread).
``v @ v`` and element-wise NumPy on small arrays keep it. Use these on the hot paths
(control thread, simulation thread).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray


def vector_norm(v: ArrayLike) -> float:
    """Euclidean norm of a small vector (any shape, flattened)."""
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    return math.sqrt(float(a @ a))


def cross3(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Cross product of two 3-vectors (``np.cross`` is ~20x slower on one pair)."""
    ax, ay, az = (float(x) for x in np.asarray(a, dtype=np.float64).reshape(3))
    bx, by, bz = (float(x) for x in np.asarray(b, dtype=np.float64).reshape(3))
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])
