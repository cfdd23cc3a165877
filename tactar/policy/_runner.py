"""Drives any :class:`tactar.robot.Robot` with a trained policy, the way teleoperation does:
TCP pose targets and gripper commands through the same interface and its safety checks.

The runner is stepped at the dataset's rate (24 Hz): each step it reads the robot and
the sensors into the dataset's keys, re-plans with the slow policy when the executed part
of the chunk is used up, and sends the fast policy's action for this step.
"""

from __future__ import annotations

import time
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from tactar.errors import InputError
from tactar.geometry import Transform
from tactar.policy._policy import Observation, RDPPolicy
from tactar.robot import ArmState, GripperCommand, Robot
from tactar.schema import Key, dataset_key, parse_dataset_key, pose9_of, transform_of


class SensorReadings(Protocol):
    """Where the runner gets what the robot does not know (by the dataset's names)."""

    def marker_flow(self, sensor: str) -> NDArray[np.floating] | None:
        """Latest raw marker flow (N, 2) in working-image pixels, or None before the first."""

    def camera_rgb(self, camera: str) -> NDArray[np.uint8] | None:
        """Latest RGB image of ``camera`` (its recorded name), or None."""

    def object_pose(self, name: str) -> Transform | None:
        """Latest pose (robot world frame) of task object ``name`` from the rig's object
        tracker (motion capture, fiducials), or None when it is not seen."""


@dataclass(frozen=True)
class RunnerConfig:
    """How the chunks are executed.

    Attributes:
        execute_steps: actions of each chunk executed before the next plan (the slow rate is
            rate / execute_steps: 24 of 32 at 24 Hz = 1 Hz); None = three quarters of the chunk.
        latency_steps: latency matching: the first actions of a new chunk that are already
            past when it arrives (inference + transport time x rate) are skipped.
        crossfade_steps: steps over which the actions go over from the rest of the old
            chunk to the new one (:meth:`RDPPolicy.install`), at most what is left of a
            chunk (chunk - execute_steps); 0 = switch at once.
        rebase_steps: a new chunk starts at the position last commanded, its offset to it
            fading out over this many steps (:meth:`RDPPolicy.install`); None: the executed
            part of the chunk (``execute_steps``) for a policy anchored at an object (whose
            chunks read the arm's place from the observation), 0 (none) for one anchored
            at the TCP.
        gripper_max_force_n: force limit of gripper closing.
        max_contact_force_n: safety stop: when the measured TCP force of any arm exceeds
            this, every arm holds and the runner stops acting (None: no limit).
    """

    execute_steps: int | None = None
    latency_steps: int = 0
    crossfade_steps: int = 0
    rebase_steps: int | None = None
    gripper_max_force_n: float = 25.0
    max_contact_force_n: float | None = 60.0


@dataclass
class RunnerStats:
    steps: int = 0
    plans: int = 0
    rejected_targets: int = 0
    plan_ms: list[float] = field(default_factory=list)
    act_ms: list[float] = field(default_factory=list)


class PolicyRunner:
    """Steps a policy against a robot; call :meth:`step` at ``policy.features.rate_hz``."""

    def __init__(self, policy: RDPPolicy, robot: Robot, readings: SensorReadings,
                 config: RunnerConfig | None = None) -> None:
        self.policy, self.robot, self.readings = policy, robot, readings
        self.config = config or RunnerConfig()
        self.execute_steps = self.config.execute_steps or max(1, 3 * policy.horizon // 4)
        if not 1 <= self.execute_steps <= policy.horizon:
            raise InputError(f"execute_steps must be in 1..{policy.horizon} (the chunk)")
        if not 0 <= self.config.latency_steps < self.execute_steps:
            raise InputError(f"latency_steps must be in 0..{self.execute_steps - 1}")
        left = policy.horizon - self.execute_steps
        self.crossfade_steps = self.config.crossfade_steps
        if not 0 <= self.crossfade_steps <= left:
            raise InputError(f"crossfade_steps must be in 0..{left} (what is left of a chunk "
                             f"after execute_steps {self.execute_steps})")
        anchored = policy.meta.window.anchor is not None
        self.rebase_steps = (self.config.rebase_steps if self.config.rebase_steps is not None
                             else self.execute_steps if anchored else 0)
        if self.rebase_steps < 0:
            raise InputError(f"rebase_steps must be >= 0, got {self.rebase_steps}")
        missing = [a for a in policy.features.arms if a not in robot.arm_names]
        if missing:
            raise InputError(
                f"the policy drives arm(s) {', '.join(missing)} that the robot does not have "
                f"(it has {', '.join(robot.arm_names)})"
            )
        self._pcas = {sensor: policy.meta.tactile_pca(sensor) for sensor in policy.meta.pcas
                      if sensor in policy.features.sensors}
        self.stats = RunnerStats()
        self.stopped: str | None = None
        """Why the runner stopped acting (the arms hold), or None while it acts."""
        self._executed = 0

    def observation(self, states: dict[str, ArmState] | None = None) -> Observation:
        """This step's observation under the dataset's keys (docs/data.md); ``states``:
        the arms' states already read this step (else they are read)."""
        f = self.policy.features
        if states is None:
            states = {arm: self.robot.get_state(arm) for arm in f.arms}
        values: dict[str, Any] = {}
        for arm in f.arms:
            s = states[arm]
            values[dataset_key(Key.ROBOT_TCP_POSE, arm)] = pose9_of(s.T_world_tcp)
            values[dataset_key(Key.ROBOT_GRIPPER_WIDTH, arm)] = np.array([s.gripper_width_m])
            values[dataset_key(Key.ROBOT_GRIPPER_FORCE, arm)] = np.array([s.gripper_force_n])
            values[dataset_key(Key.ROBOT_TCP_WRENCH, arm)] = np.asarray(s.wrench_tcp, np.float64)
        for sensor in f.sensors:
            pca = self._pcas[sensor]
            flow = self.readings.marker_flow(sensor)
            if flow is None:  # before the first frame: the unloaded gel
                flow = np.zeros((pca.marker_count, 2))
            values[dataset_key(Key.MARKER_OFFSET_EMB, sensor)] = pca.transform(flow)
        for name in f.objects:
            T = self.readings.object_pose(name)
            if T is None:
                raise InputError(f"the policy observes object {name!r} but the rig's tracker "
                                 "does not see it")
            values[dataset_key(Key.OBJECT_POSE, name)] = pose9_of(T)
        images = {}
        for key in f.cameras:
            parsed = parse_dataset_key(key)
            camera = parsed.name if parsed is not None else key
            img = self.readings.camera_rgb(camera)
            if img is None:
                raise InputError(f"camera {camera} has no image yet")
            images[key] = img
        return Observation(values, images)

    def step(self) -> None:
        """One policy step: observe, plan when due, send this step's action.

        After a safety stop it does nothing: the arms keep holding.
        """
        cfg = self.config
        if self.stopped is not None:
            return
        states = {arm: self.robot.get_state(arm) for arm in self.policy.features.arms}
        over = self.over_force(states)
        if over is not None:
            self.hold()
            self.stopped = over
            return
        obs = self.observation(states)
        self.policy.observe(obs)
        if self.policy.steps_left == 0 or self._executed >= self.execute_steps:
            t0 = time.perf_counter()
            self.policy.plan(crossfade=self.crossfade_steps, skip=cfg.latency_steps,
                             rebase=self.rebase_steps)
            self.stats.plan_ms.append((time.perf_counter() - t0) * 1e3)
            self.stats.plans += 1
            self._executed = 0
        t0 = time.perf_counter()
        try:
            targets = self.policy.act(obs)
        except FloatingPointError:
            self.hold()
            self.stopped = "non-finite action"
            raise
        self.stats.act_ms.append((time.perf_counter() - t0) * 1e3)
        self.stats.rejected_targets += self.send(targets)
        self._executed += 1
        self.stats.steps += 1

    def over_force(self, states: dict[str, ArmState]) -> str | None:
        """Why the contact force calls for the safety stop (an arm over the limit), or None."""
        return self.over_limit({arm: float(np.linalg.norm(state.wrench_tcp[:3]))
                                for arm, state in states.items()})

    def over_limit(self, forces_n: Mapping[str, float]) -> str | None:
        """Why these TCP contact forces (N, per arm) call for the safety stop, or None."""
        limit = self.config.max_contact_force_n
        if limit is None:
            return None
        for arm, force in forces_n.items():
            if force > limit:
                return f"{arm}: contact force {force:.1f} N > {limit:g} N"
        return None

    def guard(self, forces_n: Mapping[str, float]) -> bool:
        """The safety stop between policy steps, for a caller that reads the force faster than
        the policy steps (the simulator's control tick, a robot's state stream): a chunk
        executed at 24 Hz moves the arm 42 ms between two of :meth:`step`'s checks, time
        enough to press a stiff contact far past the limit. Over it, every arm holds and the
        runner stops; returns whether the runner is stopped."""
        if self.stopped is None:
            over = self.over_limit(forces_n)
            if over is not None:
                self.hold()
                self.stopped = over
        return self.stopped is not None

    def send(self, targets: dict[str, tuple[NDArray[np.float32], float]], *,
             skip: Collection[str] = ()) -> int:
        """Command each arm's (pose9, gripper width) target, except the arms in ``skip``
        (someone else drives them); returns how many targets the robot rejected."""
        rejected = 0
        for arm, (pose, width) in targets.items():
            if arm in skip:
                continue
            if self.robot.set_tcp_target(arm, transform_of(pose)) is None:
                rejected += 1
            self.robot.set_gripper(arm, GripperCommand(max(0.0, width),
                                                       self.config.gripper_max_force_n))
        return rejected

    def hold(self) -> None:
        for arm in self.policy.features.arms:
            self.robot.hold(arm)
