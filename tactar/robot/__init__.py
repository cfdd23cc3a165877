"""The robot interface every caller uses: the teleop server, the recorder, the policy runner.

A TCP target goes in; TCP pose, wrench and gripper state come out. The simulated arm
(:mod:`tactar.sim`) is the first implementation; real-arm adapters implement the same
:class:`Robot` base without touching the callers.
"""

from tactar.robot._interface import ArmState, GripperCommand, Robot
from tactar.robot._twin import (
    BodyRole,
    Shape,
    TwinBody,
    TwinElement,
    TwinMesh,
    TwinPoses,
    TwinScene,
)

__all__ = [
    "ArmState",
    "BodyRole",
    "GripperCommand",
    "Robot",
    "Shape",
    "TwinBody",
    "TwinElement",
    "TwinMesh",
    "TwinPoses",
    "TwinScene",
]
