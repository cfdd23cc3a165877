"""SimRobot: TCP tracking, limits, target safety, gripper force, wrench, real time, no NaNs."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from tactar.geometry import Transform, quat_angle, quat_from_axis_angle, quat_multiply
from tactar.robot import GripperCommand, Robot
from tactar.sim import SceneSpec, SimRobot, _panda


@pytest.fixture
def robot() -> SimRobot:
    r = SimRobot()
    r.connect()
    yield r
    r.close()


def _stream_to(
    robot: SimRobot, arm: str, T_goal: Transform, *, seconds: float, hz: float = 50.0
) -> None:
    """Send a straight-line stream of targets (as a teleoperator would) ending at T_goal."""
    T0 = robot.get_state(arm).T_world_tcp
    n = max(1, round(seconds * hz))
    ticks = round(1.0 / (hz * robot.control_dt_s))
    for k in range(1, n + 1):
        s = k / n
        p = (1 - s) * T0.position + s * T_goal.position
        assert (
            robot.set_tcp_target(arm, Transform(position=p, quat_wxyz=T_goal.quat_wxyz)) is not None
        )
        robot.step(ticks=ticks)


def test_is_a_robot_with_named_arms() -> None:
    assert isinstance(SimRobot(), Robot)
    from tactar.sim import BIMANUAL

    assert SimRobot(SceneSpec(arms=BIMANUAL)).arm_names == ("left", "right")
    with pytest.raises(KeyError, match="unknown arm"):
        SimRobot().get_state("left")


def test_reaches_a_target_10_cm_away(robot: SimRobot) -> None:
    T0 = robot.get_state("main").T_world_tcp
    q_turn = quat_from_axis_angle([0, 0, 1], np.deg2rad(20))
    goal = Transform(
        position=T0.position + [0.06, -0.05, -0.055], quat_wxyz=quat_multiply(q_turn, T0.quat_wxyz)
    )
    assert np.linalg.norm(goal.position - T0.position) > 0.095
    _stream_to(robot, "main", goal, seconds=0.6)
    robot.step(0.5)
    st = robot.get_state("main")
    assert np.linalg.norm(st.T_world_tcp.position - goal.position) < 2e-3
    assert float(quat_angle(st.T_world_tcp.quat_wxyz, goal.quat_wxyz)) < np.deg2rad(0.5)
    assert not st.holding


def test_speed_joint_limits_and_velocity_limits_hold(robot: SimRobot) -> None:
    """A target far below the base (unreachable) pulls the arm to its limits: still bounded."""
    qd_max = 0.0
    T0 = robot.get_state("main").T_world_tcp
    speeds = []
    p_prev = T0.position
    goal = T0.position + np.array([0.3, 0.4, -0.3])
    for k in range(1, 151):  # 3 s of 50 Hz targets, each step below the jump limit
        p = T0.position + (goal - T0.position) * min(1.0, k / 40)
        robot.set_tcp_target("main", Transform(position=p, quat_wxyz=T0.quat_wxyz))
        for _ in range(5):
            robot.step()
            qd_max = max(
                qd_max, float(np.max(np.abs(robot.joint_velocities("main")) / _panda.QD_MAX))
            )
            q = robot.joint_positions("main")
            assert np.all(q >= _panda.Q_MIN - 0.01) and np.all(q <= _panda.Q_MAX + 0.01)
        p_now = robot.get_state("main").T_world_tcp.position
        speeds.append(np.linalg.norm(p_now - p_prev) / (5 * robot.control_dt_s))
        p_prev = p_now
    assert qd_max < 1.05  # joint velocity limits (5 % for the servo's transient)
    assert max(speeds) < 0.5 * 1.1  # the 0.5 m/s TCP speed cap


def test_non_finite_target_is_rejected_and_the_arm_holds(robot: SimRobot, caplog) -> None:
    T0 = robot.get_state("main").T_world_tcp
    bad = Transform(position=T0.position, quat_wxyz=T0.quat_wxyz)
    object.__setattr__(bad, "position", np.array([np.nan, 0.0, 0.3]))  # bypass validation
    with caplog.at_level(logging.WARNING, logger="tactar.sim"):
        assert robot.set_tcp_target("main", bad) is None
    assert "non-finite" in caplog.text
    robot.step(0.5)
    st = robot.get_state("main")
    assert st.holding and st.T_world_target is None
    assert np.linalg.norm(st.T_world_tcp.position - T0.position) < 1e-3


def test_jump_is_rejected_and_the_arm_holds(robot: SimRobot, caplog) -> None:
    T0 = robot.get_state("main").T_world_tcp
    ok = Transform(position=T0.position + [0.03, 0, 0], quat_wxyz=T0.quat_wxyz)
    assert robot.set_tcp_target("main", ok) is not None
    robot.step(0.3)
    jump = Transform(position=T0.position + [0.03, 0.08, 0], quat_wxyz=T0.quat_wxyz)
    with caplog.at_level(logging.WARNING, logger="tactar.sim"):
        assert robot.set_tcp_target("main", jump) is None
    assert "jump" in caplog.text
    held = robot.get_state("main").T_world_tcp.position
    twist = Transform(
        position=held, quat_wxyz=quat_multiply(quat_from_axis_angle([0, 0, 1], 0.6), T0.quat_wxyz)
    )
    assert robot.set_tcp_target("main", twist) is None  # 34 deg in one command
    robot.step(0.5)
    st = robot.get_state("main")
    assert st.holding
    assert np.linalg.norm(st.T_world_tcp.position - held) < 1.5e-3


def test_out_of_workspace_target_is_clamped(robot: SimRobot, caplog) -> None:
    T0 = robot.get_state("main").T_world_tcp
    # walk down to the table surface, then ask for 3 cm below it
    _stream_to(
        robot,
        "main",
        Transform(position=T0.position * [1, 1, 0] + [0, 0, 0.02], quat_wxyz=T0.quat_wxyz),
        seconds=1.5,
    )
    below = Transform(position=T0.position * [1, 1, 0] + [0, 0, -0.01], quat_wxyz=T0.quat_wxyz)
    with caplog.at_level(logging.WARNING, logger="tactar.sim"):
        accepted = robot.set_tcp_target("main", below)
    assert accepted is not None and "clamped" in caplog.text
    assert accepted.position[2] == pytest.approx(0.01)  # table top + 1 cm
    far = Transform(position=[5.0, 0.0, 0.3], quat_wxyz=T0.quat_wxyz)
    assert robot.set_tcp_target("main", far) is None  # clamped to the reach, still a jump


def test_gripper_closes_on_an_object_with_force_near_the_limit() -> None:
    box = (
        '<body name="box" pos="0.46 0 0.40"><freejoint/>'
        '<geom class="object" type="box" size="0.02 0.015 0.02" mass="0.05"/></body>'
        '<geom type="box" size="0.02 0.02 0.19" pos="0.46 0 0.19" contype="1" conaffinity="3"/>'
    )
    robot = SimRobot(SceneSpec(worldbody=box))
    robot.reset(tcp={"main": Transform(position=[0.46, 0, 0.40], quat_wxyz=[0, 1, 0, 0])})
    robot.connect()
    robot.set_gripper("main", GripperCommand(width_m=0.0, max_force_n=20.0))
    robot.step(1.0)
    st = robot.get_state("main")
    assert st.gripper_width_m == pytest.approx(0.03, abs=1.5e-3)  # the box is 3 cm wide
    assert st.gripper_force_n == pytest.approx(20.0, rel=0.05)
    robot.set_gripper("main", GripperCommand(width_m=0.08))
    robot.step(1.0)
    st = robot.get_state("main")
    assert st.gripper_width_m > 0.075 and st.gripper_force_n < 5.0


def test_wrench_reads_a_contact() -> None:
    block = '<geom type="box" size="0.05 0.05 0.05" pos="0.46 0 0.05" contype="1" conaffinity="3"/>'
    robot = SimRobot(SceneSpec(worldbody=block))
    robot.connect()
    T0 = robot.get_state("main").T_world_tcp
    assert np.allclose(robot.get_state("main").wrench_tcp, 0.0)
    # the fingertips reach ~9 mm beyond the TCP: 4 mm above the block presses them into it
    _stream_to(
        robot, "main", Transform(position=[0.46, 0, 0.13], quat_wxyz=T0.quat_wxyz), seconds=1.5
    )
    robot.set_tcp_target("main", Transform(position=[0.46, 0, 0.104], quat_wxyz=T0.quat_wxyz))
    robot.step(0.8)
    st = robot.get_state("main")
    w = st.wrench_tcp
    assert w[2] < -5.0  # TCP z points down: the block pushes back along -z_tcp
    # the rest is friction at the fingertips (joint-space stiffness couples z and x)
    assert np.hypot(w[0], w[1]) <= 1.0 * abs(w[2])  # fingers' friction coefficient
    f_world = st.T_world_tcp.rotation @ w[:3]
    assert f_world[2] > 0.7 * abs(w[2])  # upwards in the world
    # pressing 3 mm deeper pushes harder
    robot.set_tcp_target("main", Transform(position=[0.46, 0, 0.101], quat_wxyz=T0.quat_wxyz))
    robot.step(0.5)
    assert robot.get_state("main").wrench_tcp[2] < w[2] - 5.0


def test_real_time_mode_tracks_the_wall_clock() -> None:
    robot = SimRobot()
    T0 = robot.get_state("main").T_world_tcp
    robot.start()
    try:
        t_sim0, t_wall0 = robot.time_s, time.perf_counter()
        target = Transform(position=T0.position + [0.02, 0, 0], quat_wxyz=T0.quat_wxyz)
        assert robot.set_tcp_target("main", target) is not None
        time.sleep(0.6)
        sim_dt, wall_dt = robot.time_s - t_sim0, time.perf_counter() - t_wall0
        with pytest.raises(RuntimeError, match="real time"):
            robot.step()
    finally:
        robot.close()
    assert 0.3 < sim_dt <= wall_dt + 0.05
    assert np.linalg.norm(robot.get_state("main").T_world_tcp.position - target.position) < 2e-3
    robot.close()  # twice is fine


def test_random_targets_for_minutes_never_produce_nan() -> None:
    """Three simulated minutes of random (often bad) targets and gripper commands."""
    robot = SimRobot(control_hz=100.0)
    robot.connect()
    rng = np.random.default_rng(1)
    ws = robot.arm_handles("main").workspace
    for k in range(1800):  # 10 Hz commands
        r = rng.uniform()
        if r < 0.05:
            p = np.array([np.nan, np.inf, 0.0])[rng.permutation(3)]
        elif r < 0.5:
            p = rng.uniform(ws.lo - 0.5, ws.hi + 0.5)
        else:
            p = robot.get_state("main").T_world_tcp.position + rng.normal(0, 0.03, 3)
        q = rng.normal(size=4)
        T = Transform()
        object.__setattr__(T, "position", p)
        object.__setattr__(T, "quat_wxyz", q / np.linalg.norm(q))
        robot.set_tcp_target("main", T)
        if k % 20 == 0:
            robot.set_gripper(
                "main",
                GripperCommand(
                    width_m=float(rng.uniform(-0.1, 0.2)), max_force_n=float(rng.uniform(0, 100))
                ),
            )
        robot.step(ticks=10)
        assert np.all(np.isfinite(robot.data.qpos)) and np.all(np.isfinite(robot.data.qvel))
    assert robot.time_s == pytest.approx(180.0, abs=0.1)
    st = robot.get_state("main")
    assert np.all(np.isfinite(st.wrench_tcp))
    assert robot.unstable_steps == 0
    q = robot.joint_positions("main")
    assert np.all(q >= _panda.Q_MIN - 0.02) and np.all(q <= _panda.Q_MAX + 0.02)
