"""Controllers -> arms: clutch, gripper, buttons, safety filter and deadman in one place.

:class:`Teleoperator` owns no I/O besides the :class:`tactar.robot.Robot` it drives. The
caller converts wire messages into :class:`HandSample` (robot world frame) and calls
:meth:`Teleoperator.update` per XR frame and :meth:`Teleoperator.check_deadman`
periodically. Every path that loses confidence (tracking lost, a rejected target, no
uplink, client gone) ends in ``robot.hold(arm)`` and a released clutch; engaging again
needs a fresh press of the grip button.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from tactar.geometry import Transform
from tactar.robot import GripperCommand, Robot
from tactar.teleop._clutch import Clutch
from tactar.teleop._config import TeleopSettings
from tactar.teleop._safety import SafetyFilter

HandName = Literal["left", "right"]
Action = Literal["toggle_episode", "discard_episode", "reset_tactile"]

_ACTION_OF_BUTTON: dict[str, Action] = {
    "primary": "toggle_episode",
    "secondary": "discard_episode",
    "thumbstick": "reset_tactile",
}


@dataclass(frozen=True)
class HandSample:
    """One controller in one frame, already in the robot world frame.

    Attributes:
        tracked: the pose is valid.
        T_world_ctrl: controller (grip space) pose in the robot world, None when untracked.
        trigger: index trigger value in [0, 1] (gripper: 0 open, 1 closed).
        grip: grip value in [0, 1].
        buttons: names of the pressed buttons (``grip``, ``trigger``, ``thumbstick``,
            ``primary``, ``secondary``).
    """

    tracked: bool
    T_world_ctrl: Transform | None = None
    trigger: float = 0.0
    grip: float = 0.0
    buttons: frozenset[str] = field(default_factory=frozenset)


@dataclass
class ArmStatus:
    """What the operator should see about one arm."""

    engaged: bool = False
    fault: str = ""


class _ArmChannel:
    def __init__(self, arm: str, hand: HandName, settings: TeleopSettings) -> None:
        cfg = settings.for_arm(arm)
        self.arm = arm
        self.hand = hand
        self.cfg = cfg
        self.clutch = Clutch(mode=cfg.mode, scale=cfg.scale)
        self.safety = SafetyFilter(cfg, settings)
        self.status = ArmStatus()
        self.grip_was_pressed = True  # a grip held when a client connects does not engage
        self.last_frame_ns: int | None = None
        self.last_width_m: float | None = None
        self.pickup_width_m: float | None = None
        """Gripper width the trigger must reach before it drives the gripper (a takeover
        from a policy: the fingers keep what they hold until the operator's trigger agrees)."""


class Teleoperator:
    """Drives the arms of ``robot`` from controller samples.

    Args:
        robot: a connected robot.
        settings: mapping and limits.
        on_action: called with (action, arm or None) on a button press edge:
            ``toggle_episode`` (A/X), ``discard_episode`` (B/Y), ``reset_tactile``
            (thumbstick press; the arm of that hand, or None for a hand that drives none).
    """

    def __init__(
        self,
        robot: Robot,
        settings: TeleopSettings,
        *,
        on_action: Callable[[Action, str | None], None] | None = None,
    ) -> None:
        self.robot = robot
        self.settings = settings
        self.on_action = on_action
        names = tuple(robot.arm_names)
        self._arms = {a: _ArmChannel(a, settings.hand_for_arm(a, names), settings) for a in names}
        self._last_uplink_ns: int | None = None
        self._prev_buttons: dict[str, frozenset[str]] = {"left": frozenset(), "right": frozenset()}
        self.shared = False
        """Another driver (a policy) commands the arms while their clutch is released: the
        trigger drives a gripper only while its clutch is engaged, from where it is."""

    @property
    def arm_names(self) -> tuple[str, ...]:
        return tuple(self._arms)

    def hand_of(self, arm: str) -> HandName:
        return self._arms[arm].hand

    def status(self, arm: str) -> ArmStatus:
        return self._arms[arm].status

    @property
    def any_engaged(self) -> bool:
        return any(ch.clutch.engaged for ch in self._arms.values())

    # ------------------------------------------------------------------ per frame

    def update(self, hands: dict[str, HandSample], now_ns: int) -> None:
        """Apply one XR frame received at ``now_ns`` (int64 ns, the server clock)."""
        self._last_uplink_ns = now_ns
        for ch in self._arms.values():
            self._update_arm(ch, hands.get(ch.hand), now_ns)
        self._buttons(hands)

    def _update_arm(self, ch: _ArmChannel, hand: HandSample | None, now_ns: int) -> None:
        if hand is None or not hand.tracked or hand.T_world_ctrl is None:
            if ch.clutch.engaged:
                self._stop(ch, "tracking lost")
            ch.last_frame_ns = None
            return
        pressed = "grip" in hand.buttons or hand.grip >= self.settings.grip_threshold
        rising = pressed and not ch.grip_was_pressed
        ch.grip_was_pressed = pressed
        if not pressed:
            if ch.clutch.engaged:
                ch.clutch.release()
                ch.safety.clear()
                ch.status.engaged = False
                self.robot.hold(ch.arm)
        elif rising and not ch.clutch.engaged:
            if self.shared:  # taking the arm from another driver: it yields from its next
                ch.status = ArmStatus(engaged=True)  # step, and the robot's reference becomes
                self.robot.hold(ch.arm)  # the measured pose (its last target led it)
            state = self.robot.get_state(ch.arm)
            T_tcp0 = state.T_world_tcp
            ch.clutch.engage(hand.T_world_ctrl, T_tcp0)
            ch.safety.reset(T_tcp0)
            ch.status = ArmStatus(engaged=True)
            if self.shared:
                ch.pickup_width_m = float(state.gripper_width_m)
        elif ch.clutch.engaged:
            dt_s = 0.0 if ch.last_frame_ns is None else (now_ns - ch.last_frame_ns) * 1e-9
            result = ch.safety.filter(ch.clutch.target(hand.T_world_ctrl), dt_s)
            if result.rejected or result.command is None:
                self._stop(ch, result.reason)
            elif self.robot.set_tcp_target(ch.arm, result.command) is None:
                self._stop(ch, "the robot rejected the target; press grip again")
        ch.last_frame_ns = now_ns
        if not self.shared or ch.clutch.engaged:
            self._gripper(ch, hand)

    def _gripper(self, ch: _ArmChannel, hand: HandSample) -> None:
        width = ch.cfg.gripper_max_width_m * (1.0 - min(max(hand.trigger, 0.0), 1.0))
        if ch.pickup_width_m is not None:
            if abs(width - ch.pickup_width_m) > max(self.settings.gripper_deadband_m, 0.005):
                return  # not yet where the fingers are
            ch.pickup_width_m = None
        if ch.last_width_m is not None and abs(width - ch.last_width_m) <= (
            self.settings.gripper_deadband_m
        ):
            return
        ch.last_width_m = width
        command = GripperCommand(width_m=width, max_force_n=ch.cfg.gripper_force_n)
        self.robot.set_gripper(ch.arm, command)

    def _buttons(self, hands: dict[str, HandSample]) -> None:
        arm_of_hand = {ch.hand: ch.arm for ch in self._arms.values()}
        for hand_name in ("left", "right"):
            hand = hands.get(hand_name)
            pressed = hand.buttons if hand is not None else frozenset()
            new = pressed - self._prev_buttons[hand_name]
            self._prev_buttons[hand_name] = pressed
            for button in sorted(new & _ACTION_OF_BUTTON.keys()):
                action = _ACTION_OF_BUTTON[button]
                arm = arm_of_hand.get(hand_name) if action == "reset_tactile" else None
                if self.on_action is not None:
                    self.on_action(action, arm)

    # -------------------------------------------------------------- safety stops

    def _stop(self, ch: _ArmChannel, reason: str) -> None:
        ch.clutch.release()
        ch.safety.clear()
        ch.status = ArmStatus(engaged=False, fault=reason)
        self.robot.hold(ch.arm)

    def check_deadman(self, now_ns: int, *, last_uplink_ns: int | None = None) -> bool:
        """Hold and release every engaged arm when no uplink came for the timeout.

        ``last_uplink_ns``: when the newest uplink message *arrived*, if the caller knows
        one newer than the last frame applied (a frame waiting to be processed is not
        silence). Returns True when it fired.
        """
        if self._last_uplink_ns is None or not self.any_engaged:
            return False
        last = self._last_uplink_ns
        if last_uplink_ns is not None and last_uplink_ns > last:
            last = last_uplink_ns
        silent_s = (now_ns - last) * 1e-9
        if silent_s <= self.settings.deadman_timeout_s:
            return False
        ms = round(self.settings.deadman_timeout_s * 1000)
        self.release_all(f"deadman: no uplink for {ms} ms")
        return True

    def release_all(self, reason: str) -> None:
        """Hold every arm and release every clutch (client gone, control handed over)."""
        for ch in self._arms.values():
            if ch.clutch.engaged:
                self._stop(ch, reason)
            ch.grip_was_pressed = True
            ch.last_frame_ns = None
        self._prev_buttons = {"left": frozenset(), "right": frozenset()}
