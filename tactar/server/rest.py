"""The REST API's response models (``GET /api/state``, ``/api/health``), documented in
OpenAPI at ``/api/docs``; clients parse replies with them (``ApiState.model_validate_json``)."""

from tactar.server._rest import (
    ApiState,
    ArmView,
    CalibrationView,
    ClientView,
    ControlView,
    Health,
    JointsView,
    Percentiles,
    RobotPose,
    SensorView,
)

__all__ = [
    "ApiState",
    "ArmView",
    "CalibrationView",
    "ClientView",
    "ControlView",
    "Health",
    "JointsView",
    "Percentiles",
    "RobotPose",
    "SensorView",
]
