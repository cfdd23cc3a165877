"""Safety filter: speed limits, jump guard, workspace box and orientation cone."""

from __future__ import annotations

import math

import numpy as np

from tactar.geometry import Transform, quat_angle, quat_multiply
from tactar.teleop import ArmTeleopSettings, OrientationLimit, SafetyFilter, TeleopSettings
from tests.teleop.teleop_doubles import TCP_HOME, rot

LIMITS = TeleopSettings()
DT = 1.0 / 120.0


def make_filter(**arm: object) -> SafetyFilter:
    f = SafetyFilter(ArmTeleopSettings(**arm), LIMITS)
    f.reset(TCP_HOME)
    return f


def shifted(dx: float, T: Transform = TCP_HOME) -> Transform:
    return Transform(position=T.position + np.array([dx, 0.0, 0.0]), quat_wxyz=T.quat_wxyz)


def test_small_step_passes_unchanged() -> None:
    f = make_filter()
    res = f.filter(shifted(0.003), DT)  # 3 mm in 8.3 ms = 0.36 m/s
    assert not res.rejected and res.reason == ""
    np.testing.assert_allclose(res.command.position, shifted(0.003).position)


def test_linear_speed_is_capped_at_half_a_metre_per_second() -> None:
    f = make_filter()
    res = f.filter(shifted(0.05), DT)  # 5 cm in one frame: allowed by the jump guard
    assert not res.rejected and "speed limit" in res.reason
    step = np.linalg.norm(res.command.position - TCP_HOME.position)
    assert math.isclose(step, 0.5 * DT, rel_tol=1e-9)
    # repeated frames converge to the target at <= 0.5 m/s
    positions = [f.filter(shifted(0.05), DT).command.position for _ in range(20)]
    steps = np.linalg.norm(np.diff(np.array(positions), axis=0), axis=1)
    assert np.all(steps <= 0.5 * DT + 1e-12)


def test_angular_speed_is_capped_at_one_radian_per_second() -> None:
    f = make_filter()
    turned = Transform(position=TCP_HOME.position,
                       quat_wxyz=quat_multiply(rot((0, 0, 1), 20.0), TCP_HOME.quat_wxyz))
    res = f.filter(turned, DT)
    angle = float(quat_angle(res.command.quat_wxyz, TCP_HOME.quat_wxyz))
    assert math.isclose(angle, 1.0 * DT, rel_tol=1e-6)


def test_jump_guard_rejects_more_than_6_cm_in_one_frame() -> None:
    f = make_filter()
    res = f.filter(shifted(0.061), DT)
    assert res.rejected and res.command is None and "jump guard" in res.reason
    assert f.filter(shifted(0.059), DT).rejected is False


def test_jump_guard_rejects_more_than_25_degrees_in_one_frame() -> None:
    f = make_filter()
    turned = Transform(position=TCP_HOME.position,
                       quat_wxyz=quat_multiply(rot((1, 0, 0), 26.0), TCP_HOME.quat_wxyz))
    assert f.filter(turned, DT).rejected


def test_jump_guard_compares_with_the_last_accepted_target() -> None:
    f = make_filter()
    assert f.filter(shifted(0.05), DT).rejected is False
    # a persistent 10 cm offset stays rejected: the arm never creeps towards a glitch
    assert f.filter(shifted(0.15), DT).rejected
    assert f.filter(shifted(0.15), DT).rejected


def test_workspace_box_clamps_the_position() -> None:
    f = make_filter()
    box = ArmTeleopSettings().workspace
    lo, hi = np.array(box.min_m), np.array(box.max_m)
    T = TCP_HOME
    for _ in range(400):  # walk upwards 5 cm per frame, far beyond the box top
        T = Transform(position=T.position + np.array([0.0, 0.0, 0.05]), quat_wxyz=T.quat_wxyz)
        res = f.filter(T, 0.1)
        assert res.command is not None
        assert np.all(res.command.position <= hi + 1e-12) and np.all(res.command.position >= lo)
        T = Transform(position=res.command.position, quat_wxyz=T.quat_wxyz)
    assert math.isclose(res.command.position[2], hi[2])


def test_engage_outside_the_box_does_not_pull_the_arm() -> None:
    outside = Transform(position=np.array([0.45, 0.0, 0.9]), quat_wxyz=TCP_HOME.quat_wxyz)
    f = SafetyFilter(ArmTeleopSettings(), LIMITS)
    f.reset(outside)
    res = f.filter(outside, DT)
    np.testing.assert_allclose(res.command.position, outside.position)


def test_orientation_cone_clamps_the_rotation() -> None:
    f = make_filter(orientation=OrientationLimit(center_quat_wxyz=tuple(TCP_HOME.quat_wxyz),
                                                 max_angle_rad=math.radians(30.0)))
    q = TCP_HOME.quat_wxyz
    for _ in range(100):  # tilt 10 deg per frame, allowed by the jump guard
        q = quat_multiply(rot((1, 0, 0), 10.0), q)
        res = f.filter(Transform(position=TCP_HOME.position, quat_wxyz=q), 0.2)
        q = res.command.quat_wxyz
    assert float(quat_angle(q, TCP_HOME.quat_wxyz)) <= math.radians(30.0) + 1e-6


def test_settings_refuse_unsafe_limits() -> None:
    import pydantic
    import pytest

    with pytest.raises(pydantic.ValidationError, match=r"0\.5"):
        TeleopSettings(max_speed_m_s=2.0)
    with pytest.raises(pydantic.ValidationError):
        TeleopSettings(deadman_timeout_s=1.0)
