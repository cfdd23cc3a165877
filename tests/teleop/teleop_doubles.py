"""Test doubles for the teleop tests: a kinematic robot that records every call."""

from __future__ import annotations

import numpy as np

from tactar.geometry import Transform, quat_from_axis_angle
from tactar.robot import ArmState, GripperCommand, Robot

TCP_HOME = Transform(position=np.array([0.45, 0.0, 0.3]), quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]))


class RecordingRobot(Robot):
    """Arms that reach every accepted target at once; every call is recorded."""

    def __init__(self, arms: tuple[str, ...] = ("main",), *, reject: bool = False) -> None:
        self._names = arms
        self.tcp = {a: TCP_HOME for a in arms}
        self.holding = dict.fromkeys(arms, True)
        self.gripper: dict[str, GripperCommand | None] = dict.fromkeys(arms)
        self.calls: list[tuple[str, str]] = []
        self.targets: list[tuple[str, Transform]] = []
        self.reject = reject

    @property
    def arm_names(self) -> tuple[str, ...]:
        return self._names

    def connect(self) -> None:
        self.calls.append(("connect", ""))

    def close(self) -> None:
        self.calls.append(("close", ""))

    def get_state(self, arm: str) -> ArmState:
        cmd = self.gripper[arm]
        return ArmState(time_ns=0, T_world_tcp=self.tcp[arm],
                        gripper_width_m=cmd.width_m if cmd else 0.08, holding=self.holding[arm])

    def set_tcp_target(self, arm: str, T_world_target: Transform) -> Transform | None:
        self.calls.append(("target", arm))
        if self.reject:
            self.hold(arm)
            return None
        self.targets.append((arm, T_world_target))
        self.tcp[arm] = T_world_target
        self.holding[arm] = False
        return T_world_target

    def set_gripper(self, arm: str, command: GripperCommand) -> None:
        self.calls.append(("gripper", arm))
        self.gripper[arm] = command

    def hold(self, arm: str) -> None:
        self.calls.append(("hold", arm))
        self.holding[arm] = True



def rot(axis: tuple[float, float, float], deg: float) -> np.ndarray:
    return quat_from_axis_angle(np.asarray(axis, dtype=float), np.radians(deg))
