"""Clutch maths: no jump on engage, relative motion while held, mode locks."""

from __future__ import annotations

import numpy as np

from tactar.geometry import Transform, quat_angle, quat_multiply, quat_to_matrix
from tactar.teleop import Clutch, TeleopMode, lock_rotation
from tests.teleop.teleop_doubles import TCP_HOME, rot

CTRL0 = Transform(position=np.array([0.1, -0.2, 1.1]), quat_wxyz=rot((0.3, 1.0, 0.2), 40.0))


def test_first_target_is_the_measured_tcp_exactly() -> None:
    clutch = Clutch(mode=TeleopMode.FULL, scale=0.8)
    first = clutch.engage(CTRL0, TCP_HOME)
    assert first is TCP_HOME
    again = clutch.target(CTRL0)  # controller did not move: target = TCP0
    np.testing.assert_allclose(again.position, TCP_HOME.position, atol=1e-12)
    assert float(quat_angle(again.quat_wxyz, TCP_HOME.quat_wxyz)) < 1e-9


def test_translation_is_scaled_relative_motion() -> None:
    clutch = Clutch(mode=TeleopMode.FULL, scale=0.8)
    clutch.engage(CTRL0, TCP_HOME)
    moved = Transform(position=CTRL0.position + np.array([0.1, 0.0, -0.05]),
                      quat_wxyz=CTRL0.quat_wxyz)
    T = clutch.target(moved)
    np.testing.assert_allclose(T.position, TCP_HOME.position + 0.8 * np.array([0.1, 0, -0.05]))


def test_full_mode_applies_the_world_frame_relative_rotation() -> None:
    clutch = Clutch(mode=TeleopMode.FULL)
    clutch.engage(CTRL0, TCP_HOME)
    q_delta = rot((1.0, 0.0, 0.0), 30.0)  # rotate the controller 30 deg about world x
    ctrl = Transform(position=CTRL0.position, quat_wxyz=quat_multiply(q_delta, CTRL0.quat_wxyz))
    T = clutch.target(ctrl)
    expected = quat_to_matrix(q_delta) @ TCP_HOME.rotation
    np.testing.assert_allclose(T.rotation, expected, atol=1e-9)


def test_translation_mode_keeps_the_latched_orientation() -> None:
    clutch = Clutch(mode=TeleopMode.TRANSLATION)
    clutch.engage(CTRL0, TCP_HOME)
    ctrl = Transform(position=CTRL0.position + 0.02,
                     quat_wxyz=quat_multiply(rot((0.2, 0.5, 1.0), 50.0), CTRL0.quat_wxyz))
    T = clutch.target(ctrl)
    assert float(quat_angle(T.quat_wxyz, TCP_HOME.quat_wxyz)) < 1e-9
    np.testing.assert_allclose(T.position, TCP_HOME.position + 0.02)


def test_yaw_mode_keeps_only_rotation_about_world_z() -> None:
    clutch = Clutch(mode=TeleopMode.TRANSLATION_YAW)
    clutch.engage(CTRL0, TCP_HOME)
    yaw, tilt = rot((0, 0, 1), 35.0), rot((1, 0, 0), 20.0)
    ctrl = Transform(position=CTRL0.position,
                     quat_wxyz=quat_multiply(quat_multiply(yaw, tilt), CTRL0.quat_wxyz))
    T = clutch.target(ctrl)
    # the TCP's z axis direction relative to world z is unchanged (no tilt passes) ...
    z_before = TCP_HOME.rotation[:, 2]
    z_after = T.rotation[:, 2]
    assert abs(z_before[2] - z_after[2]) < 1e-9
    # ... and a pure yaw passes through unchanged
    ctrl_yaw = Transform(position=CTRL0.position, quat_wxyz=quat_multiply(yaw, CTRL0.quat_wxyz))
    np.testing.assert_allclose(clutch.target(ctrl_yaw).rotation,
                               quat_to_matrix(yaw) @ TCP_HOME.rotation, atol=1e-9)


def test_lock_rotation_of_a_pure_swing_is_identity() -> None:
    q = rot((1, 0, 0), 180.0)
    np.testing.assert_allclose(lock_rotation(q, TeleopMode.TRANSLATION_YAW), [1, 0, 0, 0])


def test_target_needs_engage() -> None:
    clutch = Clutch()
    try:
        clutch.target(CTRL0)
    except RuntimeError as exc:
        assert "engage" in str(exc)
    else:
        raise AssertionError("target() without engage must raise")
    clutch.engage(CTRL0, TCP_HOME)
    clutch.release()
    assert not clutch.engaged
