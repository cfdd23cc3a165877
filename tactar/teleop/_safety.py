"""Safety filter between the clutch mapping and the robot.

Order per frame: reject non-finite targets; reject a jump (more than ``jump_guard_m`` /
``jump_guard_rad`` from the previous accepted raw target within one frame); clamp the
position into the workspace box and the rotation into the orientation cone; limit the
step from the previous command to ``max_speed * dt``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tactar.geometry import Transform, quat_angle, quat_normalize, quat_slerp, vector_norm
from tactar.teleop._config import ArmTeleopSettings, TeleopSettings

_MAX_DT_S = 0.05
"""Longest frame interval the speed limit credits (a late frame cannot buy a long step)."""


@dataclass(frozen=True)
class FilterResult:
    """Outcome of one frame.

    Attributes:
        command: the target to send (robot world frame), or None when rejected.
        reason: why it was rejected or changed ("" when passed unchanged).
        rejected: True when the arm must hold and the clutch be released.
    """

    command: Transform | None
    reason: str = ""
    rejected: bool = False


class SafetyFilter:
    """Per-arm workspace, orientation, speed and jump limits. Call :meth:`reset` on engage."""

    def __init__(self, arm: ArmTeleopSettings, limits: TeleopSettings) -> None:
        self._arm = arm
        self._limits = limits
        self._lo = np.asarray(arm.workspace.min_m, dtype=np.float64)
        self._hi = np.asarray(arm.workspace.max_m, dtype=np.float64)
        self._center = quat_normalize(np.asarray(arm.orientation.center_quat_wxyz))
        self._lo_eff, self._hi_eff = self._lo, self._hi
        self._max_angle_eff = arm.orientation.max_angle_rad
        self._prev_raw: Transform | None = None
        self._prev_cmd: Transform | None = None

    def reset(self, T_world_tcp: Transform) -> None:
        """Start from the measured TCP (the first target of an engage).

        A TCP already outside the box or cone widens the limits to include it for this
        engage, so engaging never pulls the arm somewhere the operator did not move it.
        """
        self._prev_raw = T_world_tcp
        self._prev_cmd = T_world_tcp
        self._lo_eff = np.minimum(self._lo, T_world_tcp.position)
        self._hi_eff = np.maximum(self._hi, T_world_tcp.position)
        angle0 = float(quat_angle(self._center, T_world_tcp.quat_wxyz))
        self._max_angle_eff = max(self._arm.orientation.max_angle_rad, angle0)

    def clear(self) -> None:
        self._prev_raw = None
        self._prev_cmd = None

    def clamp_workspace(self, T: Transform) -> Transform:
        """Position clamped into the box, rotation into the cone."""
        position = np.clip(T.position, self._lo_eff, self._hi_eff)
        q = T.quat_wxyz
        max_angle = self._max_angle_eff
        angle = float(quat_angle(self._center, q))
        if angle > max_angle:
            q = quat_slerp(self._center, q, max_angle / angle)
        return Transform(position=position, quat_wxyz=q)

    def filter(self, T_raw: Transform, dt_s: float) -> FilterResult:
        """Filter one target; ``dt_s`` is the time since the previous frame."""
        if self._prev_raw is None or self._prev_cmd is None:
            raise RuntimeError("SafetyFilter.reset() must be called on engage")
        if not (np.isfinite(T_raw.position).all() and np.isfinite(T_raw.quat_wxyz).all()):
            return FilterResult(None, "non-finite target", rejected=True)
        jump_m = vector_norm(T_raw.position - self._prev_raw.position)
        jump_rad = float(quat_angle(T_raw.quat_wxyz, self._prev_raw.quat_wxyz))
        if jump_m > self._limits.jump_guard_m or jump_rad > self._limits.jump_guard_rad:
            return FilterResult(
                None,
                f"jump guard: target moved {jump_m * 100:.1f} cm / {np.degrees(jump_rad):.0f} deg "
                "in one frame; press grip again",
                rejected=True,
            )
        self._prev_raw = T_raw
        reasons = []
        T = self.clamp_workspace(T_raw)
        if float(np.abs(T.position - T_raw.position).max()) > 1e-8:
            reasons.append("workspace")
        if float(quat_angle(T.quat_wxyz, T_raw.quat_wxyz)) > 1e-9:
            reasons.append("orientation limit")
        T, limited = self._limit_speed(T, dt_s)
        if limited:
            reasons.append("speed limit")
        self._prev_cmd = T
        return FilterResult(T, ", ".join(reasons))

    def _limit_speed(self, T: Transform, dt_s: float) -> tuple[Transform, bool]:
        assert self._prev_cmd is not None
        dt = min(max(dt_s, 0.0), _MAX_DT_S)
        max_step_m = self._limits.max_speed_m_s * dt
        max_step_rad = self._limits.max_angular_speed_rad_s * dt
        prev = self._prev_cmd
        delta = T.position - prev.position
        dist = vector_norm(delta)
        position, limited = T.position, False
        if dist > max_step_m:
            position = prev.position + delta * (max_step_m / dist)
            limited = True
        q = T.quat_wxyz
        angle = float(quat_angle(prev.quat_wxyz, q))
        if angle > max_step_rad:
            q = quat_slerp(prev.quat_wxyz, q, max_step_rad / angle)
            limited = True
        return Transform(position=position, quat_wxyz=q), limited
