"""Teleoperation mapping: controller poses -> TCP targets, with clutch, per-task modes,
safety filter (workspace, orientation, speed, jump guard), deadman and the XR calibration.

Pure logic plus the :class:`tactar.robot.Robot` it drives; the server (``tactar.server``)
feeds it from the WebSocket.
"""

from tactar.teleop._calibration import (
    CALIBRATION_FILE,
    XRCalibration,
    calibration_path,
    check_calibration,
    default_calibration,
    delete_calibration,
    load_calibration,
    save_calibration,
)
from tactar.teleop._clutch import Clutch, lock_rotation
from tactar.teleop._config import (
    ArmTeleopSettings,
    OrientationLimit,
    TeleopMode,
    TeleopSettings,
    WorkspaceBox,
)
from tactar.teleop._safety import FilterResult, SafetyFilter
from tactar.teleop._teleoperator import Action, ArmStatus, HandSample, Teleoperator

__all__ = [
    "CALIBRATION_FILE",
    "Action",
    "ArmStatus",
    "ArmTeleopSettings",
    "Clutch",
    "FilterResult",
    "HandSample",
    "OrientationLimit",
    "SafetyFilter",
    "TeleopMode",
    "TeleopSettings",
    "Teleoperator",
    "WorkspaceBox",
    "XRCalibration",
    "calibration_path",
    "check_calibration",
    "default_calibration",
    "delete_calibration",
    "load_calibration",
    "lock_rotation",
    "save_calibration",
]
