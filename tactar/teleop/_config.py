"""Typed settings of the teleoperation mapping and its safety limits."""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


MAX_REACH_M = 5.0
"""Bound of every configured position: a robot frame within a few metres of the user."""

_Coord = Annotated[float, Field(ge=-MAX_REACH_M, le=MAX_REACH_M)]


class TeleopMode(StrEnum):
    """Which degrees of freedom the controller drives (the paper's per-task modes)."""

    TRANSLATION = "translation"
    """Position only; the orientation stays at the one latched on engage (peeling)."""
    TRANSLATION_YAW = "translation_yaw"
    """Position and rotation about the world z axis."""
    FULL = "full"
    """Full 6-DoF."""


class WorkspaceBox(_Strict):
    """Axis-aligned box (robot world frame, m) the TCP target is clamped into."""

    min_m: tuple[_Coord, _Coord, _Coord] = (0.15, -0.6, 0.0)
    max_m: tuple[_Coord, _Coord, _Coord] = (0.85, 0.6, 0.7)

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceBox:
        if any(lo >= hi for lo, hi in zip(self.min_m, self.max_m, strict=True)):
            raise ValueError("workspace min_m must be below max_m on every axis")
        return self


class OrientationLimit(_Strict):
    """Cone around a nominal TCP orientation the target rotation is clamped into."""

    center_quat_wxyz: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)
    """Nominal orientation (default: TCP z pointing down); a unit quaternion."""
    max_angle_rad: float = Field(default=math.pi, gt=0.0, le=math.pi)
    """Largest rotation away from ``center_quat_wxyz``; pi means no limit."""

    @field_validator("center_quat_wxyz")
    @classmethod
    def _unit(cls, q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        norm = math.sqrt(sum(x * x for x in q))
        if abs(norm - 1.0) > 0.01:
            raise ValueError(f"must be a unit quaternion [w, x, y, z] (its norm is {norm:.3g})")
        return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


class ArmTeleopSettings(_Strict):
    """Mapping and limits of one arm."""

    mode: TeleopMode = TeleopMode.FULL
    scale: float = Field(default=1.0, gt=0.0, le=5.0, description="s in TCP0 + s*(p - p0)")
    workspace: WorkspaceBox = WorkspaceBox()
    orientation: OrientationLimit = OrientationLimit()
    gripper_max_width_m: float = Field(default=0.08, gt=0.0, le=0.3)
    gripper_force_n: float = Field(default=25.0, gt=0.0, le=200.0,
                                   description="closing force limit")


class TeleopSettings(_Strict):
    """Everything the clutch mapping, safety filter and deadman need.

    ``arms`` gives per-arm overrides by arm name; arms not listed use ``default_arm``.
    """

    default_arm: ArmTeleopSettings = ArmTeleopSettings()
    arms: dict[str, ArmTeleopSettings] = Field(default_factory=dict)
    single_arm_hand: Literal["left", "right"] = "right"
    """The controller that drives a single arm."""
    swap_hands: bool = False
    """Bimanual: left controller -> right arm and vice versa."""
    max_speed_m_s: float = Field(default=0.5, gt=0.0, le=0.5)
    max_angular_speed_rad_s: float = Field(default=1.0, gt=0.0, le=1.0)
    jump_guard_m: float = Field(default=0.06, gt=0.0, le=0.06)
    jump_guard_rad: float = Field(default=math.radians(25.0), gt=0.0, le=math.radians(25.0))
    deadman_timeout_s: float = Field(default=0.2, gt=0.0, le=0.2)
    grip_threshold: float = Field(default=0.5, gt=0.0, lt=1.0)
    """Grip value above which the clutch counts as held (besides ``buttons.grip``)."""
    gripper_deadband_m: float = Field(default=0.001, ge=0.0, le=0.01)
    xr_origin_in_world_m: tuple[_Coord, _Coord, _Coord] = (-0.6, 0.0, -0.75)
    """Default calibration: where the local-floor origin lies in the robot world frame."""

    def for_arm(self, arm: str) -> ArmTeleopSettings:
        return self.arms.get(arm, self.default_arm)

    def hand_for_arm(self, arm: str, arm_names: tuple[str, ...]) -> Literal["left", "right"]:
        """The controller that drives ``arm``."""
        if len(arm_names) == 1:
            return self.single_arm_hand
        if arm not in ("left", "right"):
            raise ValueError(f"bimanual arms must be named 'left' and 'right', got {arm!r}")
        if self.swap_hands:
            return "right" if arm == "left" else "left"
        return arm  # type: ignore[return-value]
