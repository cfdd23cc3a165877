"""Teleoperator: engage/release, gripper, buttons, hand mapping, deadman, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tactar.geometry import Transform
from tactar.teleop import HandSample, Teleoperator, TeleopMode, TeleopSettings
from tactar.teleop._config import ArmTeleopSettings
from tests.teleop.teleop_doubles import TCP_HOME, RecordingRobot, rot

MS = 1_000_000


@pytest.fixture
def robot() -> RecordingRobot:
    return RecordingRobot()
CTRL0 = Transform(position=np.array([0.0, -0.2, 1.0]), quat_wxyz=rot((0, 1, 0), 10.0))


def hand(dx: float = 0.0, *, grip: bool = False, trigger: float = 0.0,
         buttons: tuple[str, ...] = (), tracked: bool = True) -> HandSample:
    T = Transform(position=CTRL0.position + np.array([dx, 0.0, 0.0]), quat_wxyz=CTRL0.quat_wxyz)
    pressed = frozenset(buttons) | ({"grip"} if grip else frozenset())
    return HandSample(tracked, T if tracked else None, trigger, 1.0 if grip else 0.0, pressed)


def drive(teleop: Teleoperator, frames: list[HandSample], *, t0_ms: int = 0,
          hand_name: str = "right") -> int:
    t = t0_ms
    for h in frames:
        teleop.update({hand_name: h}, t * MS)
        t += 8
    return t


def test_engage_does_not_move_and_release_holds(robot: RecordingRobot) -> None:
    teleop = Teleoperator(robot, TeleopSettings())
    drive(teleop, [hand(), hand(grip=True)])
    assert teleop.status("main").engaged
    assert ("target", "main") not in robot.calls  # engaging sends nothing
    t = drive(teleop, [hand(0.002 * i, grip=True) for i in range(1, 6)], t0_ms=16)
    expected = TCP_HOME.position + np.array([0.01, 0, 0])
    np.testing.assert_allclose(robot.tcp["main"].position, expected, atol=1e-9)
    drive(teleop, [hand(0.012)], t0_ms=t)
    assert not teleop.status("main").engaged
    assert robot.calls[-1] == ("hold", "main") or ("hold", "main") in robot.calls[-2:]


def test_grip_already_held_at_connect_does_not_engage(robot: RecordingRobot) -> None:
    teleop = Teleoperator(robot, TeleopSettings())
    drive(teleop, [hand(grip=True), hand(0.01, grip=True)])
    assert not teleop.status("main").engaged
    assert ("target", "main") not in robot.calls


def test_grip_value_above_threshold_counts_as_pressed(robot: RecordingRobot) -> None:
    teleop = Teleoperator(robot, TeleopSettings())
    squeeze = HandSample(True, CTRL0, 0.0, 0.8, frozenset())
    drive(teleop, [hand(), squeeze])
    assert teleop.status("main").engaged


def test_trigger_maps_to_gripper_width_with_force_limit(robot: RecordingRobot) -> None:
    settings = TeleopSettings(default_arm=ArmTeleopSettings(gripper_max_width_m=0.08,
                                                            gripper_force_n=20.0))
    teleop = Teleoperator(robot, settings)
    drive(teleop, [hand(trigger=0.25)])
    cmd = robot.gripper["main"]
    assert math.isclose(cmd.width_m, 0.06) and cmd.max_force_n == 20.0
    drive(teleop, [hand(trigger=1.0)], t0_ms=8)
    assert robot.gripper["main"].width_m == 0.0


def test_tracking_lost_holds_and_needs_a_new_press(robot: RecordingRobot) -> None:
    teleop = Teleoperator(robot, TeleopSettings())
    t = drive(teleop, [hand(), hand(grip=True), hand(0.002, grip=True)])
    t = drive(teleop, [hand(tracked=False)], t0_ms=t)
    assert not teleop.status("main").engaged
    assert teleop.status("main").fault == "tracking lost"
    n_targets = len(robot.targets)
    t = drive(teleop, [hand(0.02, grip=True), hand(0.03, grip=True)], t0_ms=t)
    assert not teleop.status("main").engaged and len(robot.targets) == n_targets
    drive(teleop, [hand(0.03), hand(0.03, grip=True)], t0_ms=t)
    assert teleop.status("main").engaged and teleop.status("main").fault == ""


def test_jump_releases_the_clutch_and_holds(robot: RecordingRobot) -> None:
    teleop = Teleoperator(robot, TeleopSettings())
    t = drive(teleop, [hand(), hand(grip=True)])
    before = robot.tcp["main"]
    drive(teleop, [hand(0.2, grip=True)], t0_ms=t)  # 20 cm in one frame
    assert not teleop.status("main").engaged
    assert "jump guard" in teleop.status("main").fault
    assert robot.tcp["main"] is before and robot.calls[-1][0] in ("hold", "gripper")


def test_robot_rejecting_a_target_releases_the_clutch() -> None:
    robot = RecordingRobot(reject=True)
    teleop = Teleoperator(robot, TeleopSettings())
    drive(teleop, [hand(), hand(grip=True), hand(0.001, grip=True)])
    assert not teleop.status("main").engaged
    assert "rejected" in teleop.status("main").fault


def test_deadman_fires_after_200_ms_without_uplink(robot: RecordingRobot) -> None:
    teleop = Teleoperator(robot, TeleopSettings())
    t = drive(teleop, [hand(), hand(grip=True), hand(0.001, grip=True)])
    last = (t - 8) * MS
    assert teleop.check_deadman(last + 199 * MS) is False
    assert teleop.status("main").engaged
    assert teleop.check_deadman(last + 201 * MS) is True
    assert not teleop.status("main").engaged
    assert "200 ms" in teleop.status("main").fault
    assert robot.holding["main"]


def test_release_all_when_the_client_goes(robot: RecordingRobot) -> None:
    teleop = Teleoperator(robot, TeleopSettings())
    drive(teleop, [hand(), hand(grip=True)])
    teleop.release_all("client gone")
    assert not teleop.status("main").engaged and robot.calls[-1] == ("hold", "main")


def test_buttons_fire_actions_on_press_edges(robot: RecordingRobot) -> None:
    actions: list[tuple[str, str | None]] = []
    teleop = Teleoperator(robot, TeleopSettings(),
                          on_action=lambda a, arm: actions.append((a, arm)))
    drive(teleop, [hand(buttons=("primary",)), hand(buttons=("primary",)), hand(),
                   hand(buttons=("secondary", "thumbstick"))])
    assert actions == [("toggle_episode", None), ("discard_episode", None),
                       ("reset_tactile", "main")]


def test_single_arm_is_driven_by_the_configured_hand(robot: RecordingRobot) -> None:
    teleop = Teleoperator(robot, TeleopSettings(single_arm_hand="left"))
    drive(teleop, [hand(), hand(grip=True)], hand_name="right")
    assert not teleop.status("main").engaged
    drive(teleop, [hand(), hand(grip=True)], hand_name="left")
    assert teleop.status("main").engaged


def test_bimanual_hands_map_to_arms_and_swap() -> None:
    robot = RecordingRobot(("left", "right"))
    teleop = Teleoperator(robot, TeleopSettings())
    assert teleop.hand_of("left") == "left" and teleop.hand_of("right") == "right"
    drive(teleop, [hand(), hand(grip=True), hand(0.004, grip=True)], hand_name="left")
    assert teleop.status("left").engaged and not teleop.status("right").engaged
    assert {arm for arm, _ in robot.targets} == {"left"}
    swapped = Teleoperator(RecordingRobot(("left", "right")), TeleopSettings(swap_hands=True))
    assert swapped.hand_of("left") == "right"


def test_per_arm_mode_from_settings(robot: RecordingRobot) -> None:
    settings = TeleopSettings(arms={"main": ArmTeleopSettings(mode=TeleopMode.TRANSLATION)})
    teleop = Teleoperator(robot, settings)
    t = drive(teleop, [hand(), hand(grip=True)])
    tilted = HandSample(True, Transform(position=CTRL0.position,
                                        quat_wxyz=rot((1, 0, 0), 5.0)), 0.0, 1.0,
                        frozenset({"grip"}))
    teleop.update({"right": tilted}, t * MS)
    np.testing.assert_allclose(robot.tcp["main"].quat_wxyz, TCP_HOME.quat_wxyz, atol=1e-9)
