"""Abstract robot: named arms, each with a TCP pose target and a parallel gripper."""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from types import TracebackType

import numpy as np
from numpy.typing import NDArray

from tactar.geometry import Transform
from tactar.robot._twin import TwinPoses, TwinScene


@dataclass(frozen=True)
class ArmState:
    """Measured state of one arm.

    Attributes:
        time_ns: capture time (int64 ns, the robot's clock shared with the sensors).
        T_world_tcp: measured TCP pose in the robot world frame (z-up).
        wrench_tcp: (6,) external force (N) and torque (N m) on the TCP, in the TCP frame.
        gripper_width_m: measured finger opening.
        gripper_force_n: measured grasp force (>= 0).
        T_world_target: last target the arm accepted (None before the first).
        holding: True while the arm holds position (no target yet, safety hold, rejected target).
    """

    time_ns: int
    T_world_tcp: Transform
    wrench_tcp: NDArray[np.float64] = field(default_factory=lambda: np.zeros(6))
    gripper_width_m: float = 0.0
    gripper_force_n: float = 0.0
    T_world_target: Transform | None = None
    holding: bool = True

    @property
    def tcp_force_n(self) -> float:
        """Magnitude of the external force on the TCP (N)."""
        f = self.wrench_tcp
        return math.sqrt(float(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]))


@dataclass(frozen=True)
class GripperCommand:
    """Finger opening target with a force limit for closing."""

    width_m: float
    max_force_n: float = 25.0


class Robot(abc.ABC):
    """One or more arms addressed by name ("main" for a single arm, "left"/"right")."""

    @property
    @abc.abstractmethod
    def arm_names(self) -> tuple[str, ...]: ...

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection; the arms hold their current pose afterwards."""

    @abc.abstractmethod
    def close(self) -> None:
        """Hold, then release every resource. Safe to call twice."""

    @abc.abstractmethod
    def get_state(self, arm: str) -> ArmState: ...

    @abc.abstractmethod
    def set_tcp_target(self, arm: str, T_world_target: Transform) -> Transform | None:
        """Command a TCP pose (robot world frame).

        Returns the target actually accepted after clamping, or None when it was
        rejected (non-finite, out of reach, a jump); a rejected target makes the arm hold.
        """

    @abc.abstractmethod
    def set_gripper(self, arm: str, command: GripperCommand) -> None: ...

    @abc.abstractmethod
    def hold(self, arm: str) -> None:
        """Stop at the current measured pose and ignore the previous target."""

    def joint_state(self, arm: str) -> tuple[tuple[str, ...], NDArray[np.float64]] | None:
        """(joint names, positions in rad or m) of the arm and its fingers, for drawing it.

        Optional: None when the robot does not expose joints.
        """
        return None

    def twin_scene(self) -> TwinScene | None:
        """What the robot and its surroundings look like, for drawing a digital twin.

        Optional: None when the robot has no model to show (the page then draws TCPs only).
        """
        return None

    def twin_poses(self) -> TwinPoses | None:
        """Where the moving bodies of :meth:`twin_scene` are now (never waits)."""
        return None

    def __enter__(self) -> Robot:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
