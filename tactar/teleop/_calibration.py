"""Calibration between WebXR ``local-floor`` and the robot world frame, and its file.

The stored quantity is ``T_xr_world``: the pose of the robot world frame (z-up) in
``local-floor`` (y-up), as the page aligns it. The default is the standard axis mapping
(``x_robot = -z_xr, y_robot = -x_xr, z_robot = y_xr``) with the local-floor origin at
``xr_origin_in_world_m`` in the robot world (the robot base in front of the user).

Controller poses go ``T_world_ctrl = T_cal @ xr_pose_to_robot(p, q)`` where
``T_cal = T_world_xr @ T_xr_nominal`` is the correction on top of the fixed mapping, as
docs/conventions.md prescribes.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from tactar.errors import ConfigError
from tactar.geometry import (
    R_ROBOT_FROM_XR,
    Transform,
    robot_pose_to_xr,
    vector_norm,
    xr_pose_to_robot,
)
from tactar.teleop._config import MAX_REACH_M

CALIBRATION_FILE = "xr_world.json"
_FILE_SCHEMA = 1

# The fixed axis mapping as a transform: nominal robot axes <- XR axes.
_T_NOMINAL_XR = Transform.from_rotation(R_ROBOT_FROM_XR)


def default_calibration(xr_origin_in_world_m: ArrayLike) -> XRCalibration:
    """The fixed axis mapping with the local-floor origin at the given robot-world point."""
    T_world_xr = Transform(
        position=np.asarray(xr_origin_in_world_m, dtype=np.float64),
        quat_wxyz=_T_NOMINAL_XR.quat_wxyz,
    )
    return XRCalibration(T_world_xr.inverse(), is_default=True)


def check_calibration(position_m: ArrayLike, quat: ArrayLike) -> None:
    """Raise ValueError unless the robot world frame is a plausible pose in local-floor:
    finite, within :data:`MAX_REACH_M` of the floor origin, with a unit quaternion."""
    p = np.asarray(position_m, dtype=np.float64)
    q = np.asarray(quat, dtype=np.float64)
    if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p))
                                                  and np.all(np.isfinite(q))):
        raise ValueError("needs a finite position [x, y, z] and quaternion")
    distance = float(np.abs(p).max())
    if distance <= MAX_REACH_M:
        distance = vector_norm(p)
    if distance > MAX_REACH_M:
        raise ValueError(f"the robot frame would be {distance:.3g} m from the floor origin "
                         f"(at most {MAX_REACH_M:g} m)")
    norm = vector_norm(q)
    if abs(norm - 1.0) > 0.01:
        raise ValueError(f"the quaternion must have norm 1 (it has {norm:.3g})")


class XRCalibration:
    """Maps controller poses into the robot world and TCP poses back into local-floor."""

    def __init__(self, T_xr_world: Transform, *, is_default: bool = True) -> None:
        self.set(T_xr_world, is_default=is_default)

    def set(self, T_xr_world: Transform, *, is_default: bool = False) -> None:
        check_calibration(T_xr_world.position, T_xr_world.quat_wxyz)
        self.T_xr_world = T_xr_world
        self.T_world_xr = T_xr_world.inverse()
        self._T_cal = self.T_world_xr @ _T_NOMINAL_XR.inverse()
        self.is_default = is_default

    def controller_in_world(self, position_xr: ArrayLike, quat_xyzw: ArrayLike) -> Transform:
        """A WebXR grip pose (local-floor, xyzw) as ``T_world_ctrl``."""
        return self._T_cal @ xr_pose_to_robot(position_xr, quat_xyzw)

    def controller_in_xr(self, T_world_ctrl: Transform) -> tuple[np.ndarray, np.ndarray]:
        """The inverse of :meth:`controller_in_world`: the WebXR grip pose (local-floor
        position, ``[x, y, z, w]`` quaternion) that maps to ``T_world_ctrl``."""
        return robot_pose_to_xr(self._T_cal.inverse() @ T_world_ctrl)

    def tcp_in_xr(self, T_world_tcp: Transform) -> Transform:
        """``T_xr_tcp``: maps TCP-frame points into local-floor (for rendering)."""
        return self.T_xr_world @ T_world_tcp


def calibration_path(calibration_dir: str | os.PathLike[str]) -> Path:
    return Path(calibration_dir) / CALIBRATION_FILE


def load_calibration(
    calibration_dir: str | os.PathLike[str], *, xr_origin_in_world_m: ArrayLike
) -> XRCalibration:
    """The stored calibration, or the default when there is no file yet."""
    path = calibration_path(calibration_dir)
    if not path.is_file():
        return default_calibration(xr_origin_in_world_m)
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or data.get("schema") != _FILE_SCHEMA:
            got = data.get("schema") if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"schema {got!r}, expected {_FILE_SCHEMA}")
        raw = data["T_xr_world"]
        check_calibration(raw["position"], raw["quaternion_wxyz"])
        T = Transform.from_dict(raw)
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as exc:
        raise ConfigError(
            f"calibration file {path} is unreadable ({exc}); delete it to start from the "
            "default calibration and calibrate again on the page"
        ) from exc
    return XRCalibration(T, is_default=False)


def save_calibration(calibration_dir: str | os.PathLike[str], calib: XRCalibration) -> Path:
    """Write the calibration atomically; returns the file."""
    path = calibration_path(calibration_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {
        "schema": _FILE_SCHEMA,
        "description": "pose of the robot world frame in WebXR local-floor (tactar serve)",
        "saved_unix_s": time.time(),
        "T_xr_world": calib.T_xr_world.to_dict(),
    }
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".xr_world.", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2)
    os.replace(tmp, path)
    return path


def delete_calibration(calibration_dir: str | os.PathLike[str]) -> None:
    calibration_path(calibration_dir).unlink(missing_ok=True)
