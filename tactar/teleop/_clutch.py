"""The clutch mapping from a controller pose to a TCP target.

On engage the controller pose ``T_world_ctrl0`` and the measured TCP ``T_world_tcp0`` are
latched. While the clutch is held::

    p_target = p_tcp0 + s * (p_ctrl - p_ctrl0)
    R_target = lock(R_ctrl R_ctrl0^-1) R_tcp0

where ``lock`` keeps the degrees of freedom the mode allows. The first target equals the
latched TCP exactly, so engaging never makes the arm jump.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tactar.geometry import Transform, quat_conjugate, quat_multiply, quat_normalize
from tactar.teleop._config import TeleopMode

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def lock_rotation(q_rel_wxyz: NDArray[np.float64], mode: TeleopMode) -> NDArray[np.float64]:
    """The part of a world-frame relative rotation that ``mode`` lets through.

    ``translation`` -> identity; ``translation_yaw`` -> the twist about world z of the
    swing-twist decomposition; ``full`` -> unchanged.
    """
    if mode is TeleopMode.FULL:
        return quat_normalize(q_rel_wxyz)
    if mode is TeleopMode.TRANSLATION:
        return _IDENTITY.copy()
    w, z = float(q_rel_wxyz[0]), float(q_rel_wxyz[3])
    if w * w + z * z < 1e-12:  # a pure 180-degree swing: no defined twist
        return _IDENTITY.copy()
    return quat_normalize(np.array([w, 0.0, 0.0, z]))


class Clutch:
    """Relative (clutched) mapping of one controller onto one arm."""

    def __init__(self, *, mode: TeleopMode = TeleopMode.FULL, scale: float = 1.0) -> None:
        self.mode = mode
        self.scale = float(scale)
        self._ctrl0: Transform | None = None
        self._tcp0: Transform | None = None

    @property
    def engaged(self) -> bool:
        return self._ctrl0 is not None

    def engage(self, T_world_ctrl: Transform, T_world_tcp: Transform) -> Transform:
        """Latch both poses; returns the first target (= the measured TCP)."""
        self._ctrl0 = T_world_ctrl
        self._tcp0 = T_world_tcp
        return T_world_tcp

    def release(self) -> None:
        self._ctrl0 = None
        self._tcp0 = None

    def target(self, T_world_ctrl: Transform) -> Transform:
        """The TCP target for the current controller pose (robot world frame)."""
        if self._ctrl0 is None or self._tcp0 is None:
            raise RuntimeError("clutch is not engaged; call engage() first")
        position = self._tcp0.position + self.scale * (
            T_world_ctrl.position - self._ctrl0.position
        )
        q_rel = quat_multiply(T_world_ctrl.quat_wxyz, quat_conjugate(self._ctrl0.quat_wxyz))
        q = quat_multiply(lock_rotation(q_rel, self.mode), self._tcp0.quat_wxyz)
        return Transform(position=position, quat_wxyz=q)
