"""XR calibration: the default axis mapping, and the file under calibration/."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tactar.errors import ConfigError
from tactar.geometry import Transform, quat_from_axis_angle
from tactar.teleop import (
    XRCalibration,
    calibration_path,
    default_calibration,
    load_calibration,
    save_calibration,
)

ORIGIN = (-0.6, 0.0, -0.75)


def test_default_maps_y_up_to_z_up_with_the_base_in_front() -> None:
    calib = default_calibration(ORIGIN)
    # 1 m forward (-z in XR) at 1 m height -> robot +x, z = 1 - 0.75
    T = calib.controller_in_world([0.0, 1.0, -1.0], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(T.position, [-0.6 + 1.0, 0.0, 0.25], atol=1e-12)
    # XR +x (the user's right) is robot -y
    T = calib.controller_in_world([1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(T.position, [-0.6, -1.0, -0.75], atol=1e-12)


def test_tcp_in_xr_inverts_the_world_mapping() -> None:
    calib = default_calibration(ORIGIN)
    T_world_tcp = Transform(position=np.array([0.4, 0.1, 0.2]),
                            quat_wxyz=quat_from_axis_angle([0, 1, 0], 2.0))
    T_xr_tcp = calib.tcp_in_xr(T_world_tcp)
    p_tcp = np.array([0.01, 0.02, 0.03])
    np.testing.assert_allclose(calib.T_world_xr.apply(T_xr_tcp.apply(p_tcp)),
                               T_world_tcp.apply(p_tcp), atol=1e-12)


def test_controller_rotation_about_xr_up_is_robot_yaw() -> None:
    calib = default_calibration(ORIGIN)
    a = calib.controller_in_world([0, 1, 0], [0, 0, 0, 1])
    q_xyzw = np.r_[np.sin(0.25) * np.array([0.0, 1.0, 0.0]), np.cos(0.25)]  # 0.5 rad about +y_xr
    b = calib.controller_in_world([0, 1, 0], q_xyzw)
    R_rel = b.rotation @ a.rotation.T
    expected = Transform(quat_wxyz=quat_from_axis_angle([0, 0, 1], 0.5)).rotation
    np.testing.assert_allclose(R_rel, expected, atol=1e-12)


def test_saved_calibration_is_loaded_next_time(tmp_path: Path) -> None:
    assert load_calibration(tmp_path, xr_origin_in_world_m=ORIGIN).is_default
    T = Transform(position=np.array([0.3, 0.0, -0.5]),
                  quat_wxyz=quat_from_axis_angle([0, 1, 0], 0.3))
    path = save_calibration(tmp_path, XRCalibration(T, is_default=False))
    assert path == calibration_path(tmp_path) and path.parent == tmp_path
    loaded = load_calibration(tmp_path, xr_origin_in_world_m=ORIGIN)
    assert not loaded.is_default
    np.testing.assert_allclose(loaded.T_xr_world.as_matrix(), T.as_matrix(), atol=1e-12)


def test_a_broken_file_says_how_to_fix_it(tmp_path: Path) -> None:
    calibration_path(tmp_path).write_text(json.dumps({"schema": 99}))
    with pytest.raises(ConfigError, match="delete it"):
        load_calibration(tmp_path, xr_origin_in_world_m=ORIGIN)
