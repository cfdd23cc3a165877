"""Target filtering shared by every simulated arm: finite, inside the workspace, no jumps."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from tactar.geometry import Transform, quat_angle, vector_norm

log = logging.getLogger("tactar.sim")


class WarningLimiter:
    """Logs a warning at most once per ``period_s`` per (arm, kind): targets stream at up to
    60 Hz, and a stream of bad ones must not flood the log."""

    def __init__(self, period_s: float = 1.0) -> None:
        self.period_s = period_s
        self._last: dict[tuple[str, str], float] = {}
        self.counts: dict[str, int] = {}

    def warn(self, arm: str, kind: str, msg: str, *args: object) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last.get((arm, kind), -1e18) >= self.period_s:
            self._last[(arm, kind)] = now
            log.warning(msg, *args)


@dataclass(frozen=True)
class Workspace:
    """Allowed TCP positions of one arm: a world-frame box intersected with a reach sphere.

    Attributes:
        lo, hi: (3,) box corners, metres, world frame.
        shoulder: (3,) centre of the reach sphere (the arm's joint-2 axis), world frame.
        reach_m: sphere radius.
    """

    lo: np.ndarray
    hi: np.ndarray
    shoulder: np.ndarray
    reach_m: float = 0.82

    @classmethod
    def for_base(cls, base_pos: np.ndarray, *, table_z_m: float = 0.0) -> Workspace:
        b = np.asarray(base_pos, dtype=np.float64)
        return cls(
            lo=np.array([b[0] + 0.12, b[1] - 0.65, table_z_m + 0.01]),
            hi=np.array([b[0] + 0.85, b[1] + 0.65, b[2] + 0.95]),
            shoulder=b + np.array([0.0, 0.0, 0.333]),
        )

    def clamp(self, p: np.ndarray) -> np.ndarray:
        q = np.clip(p, self.lo, self.hi)
        r = q - self.shoulder
        n = vector_norm(r)
        if n > self.reach_m:
            q = self.shoulder + r * (self.reach_m / n)
            q = np.clip(q, self.lo, self.hi)
        return q


@dataclass(frozen=True)
class SafetyLimits:
    """Per-command limits (SpesRobotics-style jump guard) and the setpoint's speed and
    acceleration limits (Flexiv caps 0.5 m/s and 1 rad/s)."""

    max_jump_m: float = 0.06
    max_jump_rad: float = np.deg2rad(25.0)
    max_speed_m_s: float = 0.5
    max_accel_m_s2: float = 3.0
    max_angular_speed_rad_s: float = 1.0


def is_finite_pose(T: Transform) -> bool:
    return bool(np.isfinite(T.position).all() and np.isfinite(T.quat_wxyz).all())


def filter_target(
    T: Transform,
    *,
    reference: Transform,
    workspace: Workspace,
    limits: SafetyLimits,
    arm: str,
    warner: WarningLimiter,
) -> Transform | None:
    """The target to accept, or None to reject it (the caller then holds).

    ``reference`` is the last accepted target, or the measured TCP while holding.
    """
    if not is_finite_pose(T) or vector_norm(T.quat_wxyz) < 0.5:
        warner.warn(arm, "nonfinite", "arm %s: non-finite target rejected; holding", arm)
        return None
    p = workspace.clamp(T.position)
    if float(np.abs(p - T.position).max()) > 1e-9:
        warner.warn(
            arm,
            "clamp",
            "arm %s: target %s outside the workspace, clamped to %s",
            arm,
            np.round(T.position, 3).tolist(),
            np.round(p, 3).tolist(),
        )
        T = Transform(position=p, quat_wxyz=T.quat_wxyz)
    jump_m = vector_norm(T.position - reference.position)
    jump_rad = float(quat_angle(T.quat_wxyz, reference.quat_wxyz))
    if jump_m > limits.max_jump_m or jump_rad > limits.max_jump_rad:
        warner.warn(
            arm,
            "jump",
            "arm %s: target jump of %.3f m / %.1f deg rejected (limits %.3f m / %.1f deg); holding",
            arm,
            jump_m,
            np.rad2deg(jump_rad),
            limits.max_jump_m,
            np.rad2deg(limits.max_jump_rad),
        )
        return None
    return T
