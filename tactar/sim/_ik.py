"""Differential IK: damped least squares on the commanded joint positions.

The IK integrates the *commanded* joint positions (not the measured ones), so the arm
behaves like a stiff joint-space impedance around the IK solution: pressing a target into
an object produces a force that grows with the penetration of the target, as on a real
arm under Cartesian impedance control.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import NDArray

from tactar.geometry import vector_norm
from tactar.sim import _panda

Array = NDArray[np.float64]


def rotation_error(R_target: Array, R: Array) -> Array:
    """Rotation vector (world frame) taking ``R`` to ``R_target``."""
    R_err = R_target @ R.T
    cos = np.clip((np.trace(R_err) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    axis = np.array(
        [R_err[2, 1] - R_err[1, 2], R_err[0, 2] - R_err[2, 0], R_err[1, 0] - R_err[0, 1]]
    )
    s = math.sqrt(float(axis @ axis))
    if angle < 1e-9:
        return np.zeros(3)
    if s < 1e-9:  # 180 degrees: axis from the symmetric part
        M = (R_err + np.eye(3)) / 2.0
        axis = M[:, int(np.argmax(np.diag(M)))]
        return angle * axis / vector_norm(axis)
    return angle * axis / s


class ArmIK:
    """DLS IK of one arm on a private kinematics-only ``MjData``.

    Args:
        model: the scene model.
        prefix: arm name prefix (``"main/"``).
    """

    def __init__(self, model: mujoco.MjModel, prefix: str, *, damping: float = 0.03) -> None:
        self._m = model
        self._d = mujoco.MjData(model)
        joints = [model.joint(f"{prefix}joint{i + 1}") for i in range(7)]
        self.qpos_adr = np.array([j.qposadr[0] for j in joints])
        self.dof_adr = np.array([j.dofadr[0] for j in joints])
        self.site_id = model.site(f"{prefix}tcp").id
        self.q_min = _panda.Q_MIN + 0.02
        self.q_max = _panda.Q_MAX - 0.02
        self.damping = damping
        self._centre = (self.q_max + self.q_min) / 2
        self._half_span = (self.q_max - self.q_min) / 2
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._J = np.zeros((6, 7))

    def fk(self, q: Array) -> tuple[Array, Array]:
        """TCP position (3,) and rotation (3, 3) in world at joint positions ``q`` (7,)."""
        self._d.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self._m, self._d)
        return self._d.site_xpos[self.site_id].copy(), self._d.site_xmat[self.site_id].reshape(
            3, 3
        ).copy()

    def jacobian(self) -> Array:
        """(6, 7) [linear; angular] Jacobian at the last :meth:`fk` configuration."""
        mujoco.mj_comPos(self._m, self._d)
        mujoco.mj_jacSite(self._m, self._d, self._jacp, self._jacr, self.site_id)
        J = self._J
        J[:3] = self._jacp[:, self.dof_adr]
        J[3:] = self._jacr[:, self.dof_adr]
        return J.copy()

    def step(
        self,
        q: Array,
        pos_target: Array,
        R_target: Array,
        *,
        dq_max: Array,
        max_tcp_step_m: float | None = None,
        q_rest: Array = _panda.Q_HOME,
        null_gain: float = 0.05,
    ) -> Array:
        """One IK step from ``q`` towards the target, each joint moving at most ``dq_max``
        and the TCP at most ``max_tcp_step_m`` (checked on the forward kinematics, so it
        also holds near singularities where the linearisation is poor)."""
        pos, R = self.fk(q)
        err = np.concatenate([pos_target - pos, rotation_error(R_target, R)])
        J = self.jacobian()
        JJt = J @ J.T
        JJt[np.diag_indices(6)] += self.damping**2
        # secondary task: stay near the rest posture and away from the joint limits,
        # projected into the null space: dq = J+ err + (I - J+ J) null
        limit_push = -(((q - self._centre) / self._half_span) ** 9)
        null = null_gain * (q_rest - q) + 0.2 * limit_push
        sol = np.linalg.solve(JJt, np.column_stack([err, J @ null]))
        dq = J.T @ (sol[:, 0] - sol[:, 1]) + null
        scale = np.max(np.abs(dq) / dq_max)
        if scale > 1.0:
            dq /= scale
        q_next = np.clip(q + dq, self.q_min, self.q_max)
        if max_tcp_step_m is not None:
            for _ in range(4):
                step = self.fk(q_next)[0] - pos
                moved = math.sqrt(float(step @ step))
                if moved <= max_tcp_step_m * 1.02:
                    break
                q_next = q + (q_next - q) * (max_tcp_step_m / moved)
        return q_next

    def solve(
        self, q0: Array, pos_target: Array, R_target: Array, *, iterations: int = 300
    ) -> Array:
        """Iterate :meth:`step` to convergence (used to place an arm at reset)."""
        q = np.asarray(q0, dtype=np.float64).copy()
        for _ in range(iterations):
            q = self.step(q, pos_target, R_target, dq_max=np.full(7, 0.2))
            pos, R = self.fk(q)
            if (
                np.linalg.norm(pos - pos_target) < 1e-5
                and np.linalg.norm(rotation_error(R_target, R)) < 1e-4
            ):
                break
        return q
