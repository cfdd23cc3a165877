"""Headless scripted demonstrations in the simulator, recorded like real ones
(``tactar record --sim --task wipe --scripted --episodes N --out DIR``)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from tactar.errors import ConfigError
from tactar.geometry import Transform
from tactar.record._hooks import RecordingRobot
from tactar.record._recorder import EpisodeInfo, Recorder, RecorderConfig, SensorInfo
from tactar.schema import stream_name
from tactar.tactile import MarkerFrame

if TYPE_CHECKING:
    from tactar.sim import SimRobot

log = logging.getLogger("tactar.record")
PUSH_IN_CONTACT = ("any", "across", "along")


@dataclass(frozen=True)
class SimRecordConfig:
    """Scripted episodes to record.

    Attributes:
        task: "wipe", "peel" or "lift".
        episodes: number of episodes; episode k uses seed ``seed + k``.
        out_dir: folder of the episode files.
        scripted: drive the arms with the task's scripted expert (else they hold still).
        variation: "none", "before-contact" or "after-contact".
        seconds: simulated seconds per episode (None: the task's default).
        seed: first seed.
        state_hz: arm state rate.
        tactile: record the gel pads (ground-truth marker flow at the sensor rate).
        tactile_images: also render and record the pads' marker images.
        cameras: record the wrist (and external) cameras.
        camera_fps / camera_size: camera rate and (width, height).
        success_score: score at or above which an episode is labelled "success".
        push_m: largest push of the expert's targets (0: none): DART-style corrective
            demonstrations (see :class:`PushedTargets`); the recorded commands are the
            expert's own, so the data shows how it brings the arm back.
        push_every_s: mean time between pushes.
        push_in_contact: "any" (pushes in every direction all the time), "across" (while
            the arm's TCP force is above 1 N, no push along the tool's axis: a push into or
            off the surface fights the expert's force regulation, whose answer then shows
            in the data as a policy's reason to lift off) or "along" (in contact, every push
            is turned onto the tool's axis: the force changes that the arm's own motion did
            not cause, and the expert's answer to them, are what a fast policy fed the force
            can learn to react from).
        push_lift_m: with ``push_in_contact="along"``, also lift the arm off once per
            episode, 0.2-1.2 s after it first presses on something, by 0.5-1 times this much
            along the tool (0: no lift): the demonstrations then show the tool well clear of
            a surface it was pressing on, and the expert coming back down to it without
            moving on (where a policy that lost the surface must go).
        placements: the start placement of each episode (one row per episode: unit
            coordinates of the task's ``placement_ranges``, e.g. from
            :func:`tactar.sim.tasks.stratified_placements`); None: each drawn from its seed.
    """

    task: str = "wipe"
    episodes: int = 1
    out_dir: Path = Path("recordings")
    scripted: bool = True
    variation: str = "none"
    seconds: float | None = None
    seed: int = 0
    state_hz: float = 120.0
    tactile: bool = True
    tactile_images: bool = True
    cameras: bool = True
    camera_fps: float = 30.0
    camera_size: tuple[int, int] = (320, 240)
    success_score: float = 1.0
    push_m: float = 0.0
    push_every_s: float = 1.5
    push_in_contact: str = "any"
    push_lift_m: float = 0.0
    placements: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if not (0.0 <= self.push_m <= 0.03):
            raise ConfigError(f"--push must be within 0 .. 0.03 m, got {self.push_m}")
        if self.push_in_contact not in PUSH_IN_CONTACT:
            raise ConfigError(f"--push-in-contact must be one of {', '.join(PUSH_IN_CONTACT)}, "
                              f"got {self.push_in_contact!r}")
        if not (0.0 <= self.push_lift_m <= 0.08):
            raise ConfigError(f"--push-lift must be within 0 .. 0.08 m, got {self.push_lift_m}")
        if self.push_lift_m and (self.push_in_contact != "along" or not self.push_m):
            raise ConfigError("--push-lift lifts the arm off a surface it presses on, a push "
                              "along the tool: it needs --push and --push-in-contact along")
        if not self.push_every_s > 0:
            raise ConfigError(f"push_every_s must be > 0 s, got {self.push_every_s}")
        if self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {self.episodes}")
        if self.seconds is not None and not (np.isfinite(self.seconds) and self.seconds > 0):
            raise ConfigError(f"--seconds must be a positive number, got {self.seconds}")
        if self.placements is not None and len(self.placements) != self.episodes:
            raise ConfigError(f"{len(self.placements)} placements for {self.episodes} "
                              "episodes: give one per episode")


def _clock_of(robot: Any) -> Callable[[], int]:
    return lambda: robot.time_ns


def record_sim_episodes(
    config: SimRecordConfig, *, on_episode: Callable[[EpisodeInfo], None] | None = None
) -> list[EpisodeInfo]:
    """Record ``config.episodes`` simulated episodes; returns what each wrote."""
    import tactar.sim  # noqa: F401  - sets MUJOCO_GL before mujoco loads
    from tactar.sim import open_episode
    from tactar.sim.tasks import EXPERT_HZ

    infos = []
    for k in range(config.episodes):
        seed = config.seed + k
        with open_episode(
            config.task,
            variation=config.variation,
            seed=seed,
            tactile=config.tactile,
            tactile_images=config.tactile_images,
            cameras=config.cameras,
            camera_size=config.camera_size,
            camera_fps=config.camera_fps,
            **({} if config.placements is None else {"placement": config.placements[k]}),
        ) as ep:
            task, robot = ep.task, ep.robot
            with sim_recorder(ep, config.out_dir, config.task) as rec:
                rec.start_episode(
                    metadata={
                        "source": "sim",
                        "scripted": config.scripted,
                        "variation": config.variation,
                        "seed": seed,
                        "push_m": config.push_m,
                        "push_in_contact": config.push_in_contact,
                        "push_lift_m": config.push_lift_m,
                        # where the objects started (the task's placement_ranges' units)
                        "placement": [round(float(v), 6) for v in task.placement],
                        "placement_from": "seed" if config.placements is None else "given",
                        "robot": {"arms": list(robot.arm_names)},
                    }
                )
                seconds = config.seconds if config.seconds is not None else task.default_seconds
                # the wrapper hands SimRobot's extras (time_ns, tick callbacks) through
                driven: Any = robot
                if config.push_m > 0:
                    driven = PushedTargets(robot, max_m=config.push_m, every_s=config.push_every_s,
                                           rng=np.random.default_rng([seed, 1]),
                                           in_contact=config.push_in_contact,
                                           lift_m=config.push_lift_m)
                recording = RecordingRobot(driven, rec, source="expert")
                expert = task.expert(cast("SimRobot", recording)) if config.scripted else None
                drive = _ExpertDriver(expert, max(1, round(1.0 / (EXPERT_HZ * robot.control_dt_s))))
                record_loop(ep, rec, seconds=seconds, drive=drive, state_hz=config.state_hz,
                            variation=config.variation)
                score = float(task.score())
                label = "success" if score >= config.success_score else "failure"
                info = rec.stop_episode(
                    label, score=score, notes=f"scripted expert, task info {task.info()}"
                )
        assert info is not None
        infos.append(info)
        if on_episode is not None:
            on_episode(info)
    return infos


class PushedTargets:
    """The robot the expert drives, with its TCP targets pushed now and then (DART-style
    demonstrations: Laskey et al., 2017).

    A scripted expert is perfect: its demonstrations never leave a thin path, and a policy a
    few millimetres off it sees what no demonstration showed (and did nothing about it). Here
    every ``every_s`` on average (at random) each arm's target is pushed by up to ``max_m``
    in a random direction (ramped in over 0.15 s, held 0.25 s, ramped out over 0.3 s) on its
    way to the robot; the recorder above this wrapper writes the expert's own target, so the
    demonstrations show the arm off its path and the expert's command bringing it back (or,
    in contact, the force it reacts to). While the TCP force is above ``CONTACT_N``,
    ``in_contact="across"`` takes the part along the tool's axis out of a push, and
    ``"along"`` turns the whole push onto that axis (into or off the surface, by the sign of
    its axial part). With ``lift_m``, each arm is also lifted off once per episode soon
    after it first presses on something, by 0.5-1 times ``lift_m`` along the tool's axis:
    the demonstrations show the tool well clear of the surface mid-task and the expert's
    target down on it. Everything else is passed through.
    """

    RAMP_IN_S, HOLD_S, RAMP_OUT_S = 0.15, 0.25, 0.3
    LIFT_HOLD_S, LIFT_OUT_S = 0.4, 1.0  # let down slowly: the expert's force loop takes over
    CONTACT_N = 1.0

    def __init__(self, robot: Any, *, max_m: float, every_s: float,
                 rng: np.random.Generator, in_contact: str = "any",
                 lift_m: float = 0.0) -> None:
        if in_contact not in PUSH_IN_CONTACT:
            raise ConfigError(f"in_contact must be one of {', '.join(PUSH_IN_CONTACT)}, "
                              f"got {in_contact!r}")
        if lift_m and in_contact != "along":
            raise ConfigError("lift_m needs in_contact='along'")
        self.robot, self.max_m, self.every_s, self.rng = robot, max_m, every_s, rng
        self.in_contact, self.lift_m = in_contact, lift_m
        self._push: dict[str, tuple[float, np.ndarray]] = {}  # arm -> (start s, vector)
        self._next: dict[str, float] = {}
        # its own stream: the pushes are those of the same episode without lifts
        self._lift_rng = rng.spawn(1)[0]
        self._lift: dict[str, tuple[float, np.ndarray]] = {}  # arm -> (start s, vector)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.robot, name)

    def offset(self, arm: str, t_s: float) -> np.ndarray:
        """The push on ``arm``'s target at simulated time ``t_s`` (m, world frame)."""
        if arm not in self._next:
            self._next[arm] = t_s + float(self.rng.exponential(self.every_s))
        if arm not in self._push and t_s >= self._next[arm]:
            v = self.rng.normal(size=3)
            length = float(self.rng.uniform(0.3, 1.0)) * self.max_m
            v *= length / max(float(np.linalg.norm(v)), 1e-9)
            self._push[arm] = (t_s, v)
        if arm not in self._push:
            return np.zeros(3)
        start, v = self._push[arm]
        pushed = self._ramped(v, t_s - start, self.HOLD_S, self.RAMP_OUT_S)
        if pushed is not None:
            return pushed
        del self._push[arm]
        self._next[arm] = t_s + float(self.rng.exponential(self.every_s))
        return np.zeros(3)

    def lift(self, arm: str, t_s: float, state: Any) -> np.ndarray | None:
        """The lift on ``arm``'s target at ``t_s`` (m, world frame), None outside one: once
        per episode, 0.2-1.2 s after the arm first presses on something (TCP force above
        ``CONTACT_N``), off along the tool's axis, held, then let down slowly."""
        if arm not in self._lift:
            if not self._pressing(state):
                return None
            length = float(self._lift_rng.uniform(0.5, 1.0)) * self.lift_m
            self._lift[arm] = (t_s + float(self._lift_rng.uniform(0.2, 1.2)),
                               -length * state.T_world_tcp.rotation[:, 2])
        start, v = self._lift[arm]
        age = t_s - start
        return None if age < 0 else self._ramped(v, age, self.LIFT_HOLD_S, self.LIFT_OUT_S)

    def _ramped(self, v: np.ndarray, age: float, hold_s: float,
                out_s: float) -> np.ndarray | None:
        """``v`` ``age`` s into a push: ramped in over ``RAMP_IN_S``, held ``hold_s``,
        ramped out over ``out_s``; None once it is over."""
        if age < self.RAMP_IN_S:
            return v * (age / self.RAMP_IN_S)
        if age < self.RAMP_IN_S + hold_s:
            return v
        out = age - self.RAMP_IN_S - hold_s
        return v * (1.0 - out / out_s) if out < out_s else None

    def _pressing(self, state: Any) -> bool:
        return float(np.linalg.norm(state.wrench_tcp[:3])) > self.CONTACT_N

    def set_tcp_target(self, arm: str, T_world_target: Transform) -> Transform | None:
        t_s = float(self.robot.time_s)
        push = self.offset(arm, t_s)
        turn = self.in_contact != "any" and bool(push.any())
        state = self.robot.get_state(arm) if self.lift_m or turn else None
        lift = self.lift(arm, t_s, state) if self.lift_m else None
        if lift is not None:
            push = lift  # in place of any push meanwhile
        elif turn:
            assert state is not None
            if self._pressing(state):
                axis = state.T_world_tcp.rotation[:, 2]  # the tool's axis, world frame
                axial = float(push @ axis)
                if self.in_contact == "across":
                    push = push - axial * axis
                else:
                    push = (1.0 if axial >= 0 else -1.0) * float(np.linalg.norm(push)) * axis
        pushed = Transform(position=np.asarray(T_world_target.position) + push,
                           quat_wxyz=T_world_target.quat_wxyz)
        return self.robot.set_tcp_target(arm, pushed)


class _ExpertDriver:
    """Advances a scripted expert every ``every`` control ticks until it is done."""

    def __init__(self, expert: Any, every: int) -> None:
        self.expert, self.every = expert, every

    def __call__(self, tick: int) -> None:
        if self.expert is not None and tick % self.every == 0:
            try:
                next(self.expert)
            except StopIteration:
                self.expert = None


def stream_names(ep: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """The episode's pads and cameras by their recorded (and exported) names."""
    sensors = {stream_name(s.name): s for s in ep.sensors}
    cameras = {stream_name(c.name): c for c in ep.cameras}
    return sensors, cameras


def sim_recorder(ep: Any, out_dir: Path, task: str) -> Recorder:
    """A recorder on the simulated clock for every stream of ``ep`` (open it with ``with``)."""
    sensors, cameras = stream_names(ep)
    cfg = RecorderConfig(
        out_dir=out_dir,
        task=task,
        overflow="wait",
        sensors={n: SensorInfo(s.profile.name, s.arm) for n, s in sensors.items()},
        cameras=tuple(cameras),
    )
    return Recorder(cfg, clock=_clock_of(ep.robot), clock_name="sim")


def record_loop(ep: Any, rec: Recorder, *, seconds: float, drive: Callable[[int], None],
                state_hz: float = 120.0, variation: str = "none") -> None:
    """Step ``ep`` for ``seconds``, calling ``drive(tick)`` before each control tick (the
    expert or a policy commands the arms there) and recording every stream as it comes."""
    task, robot = ep.task, ep.robot
    sensors, cameras = stream_names(ep)
    n_ticks = max(1, round(seconds / robot.control_dt_s))
    state_period = round(1e9 / state_hz)
    joint_period = round(1e9 / 30.0)
    next_joints = robot.time_ns
    joint_names = {
        a: [f"{a}/joint{i}" for i in range(1, 8)] + [f"{a}/finger_a", f"{a}/finger_b"]
        for a in robot.arm_names
    }
    joint_adr = {
        a: [robot.model.joint(n).qposadr[0] for n in names] for a, names in joint_names.items()
    }
    next_state = robot.time_ns
    seen_tactile = {n: -1 for n in sensors}
    seen_camera = {n: 0 for n in cameras}
    events = {"first_contact": False, "perturbation": False}
    for k in range(n_ticks):
        drive(k)
        robot.step()
        t = robot.time_ns
        if t >= next_state:
            next_state += state_period
            for arm in robot.arm_names:
                rec.write_arm_state(arm, robot.get_state(arm))
        if t >= next_joints:
            next_joints += joint_period
            for arm in robot.arm_names:
                rec.write_joint_state(arm, joint_names[arm], robot.data.qpos[joint_adr[arm]], t)
            for name, T in task.object_poses().items():
                rec.write_object_pose(name, T, t)
        for name, s in sensors.items():
            sample = s.latest
            if sample is not None and sample.index != seen_tactile[name]:
                seen_tactile[name] = sample.index
                n = sample.reference_px.shape[0]
                frame = MarkerFrame(
                    time_ns=sample.time_ns,
                    index=sample.index,
                    reference_px=sample.reference_px,
                    flow_px=sample.flow_px,
                    valid=np.ones(n, bool),
                    inferred=np.zeros(n, bool),
                    frame_valid=True,
                    image_size=(s.profile.image_shape[1], s.profile.image_shape[0]),
                )
                rec.write_marker_frame(name, frame)
                if sample.image is not None:
                    from tactar.camera import Frame

                    rec.write_image(
                        name, Frame(sample.image, sample.time_ns, sample.index), tactile=True
                    )
        for name, cam in cameras.items():
            if cam.frame_count > seen_camera[name]:
                seen_camera[name] = cam.frame_count
                frame = cam.read()
                if frame is not None:
                    rec.write_image(name, frame)
        if not events["first_contact"] and task.first_contact_s is not None:
            events["first_contact"] = True
            rec.write_event("first_contact", {"time_s": task.first_contact_s})
        if not events["perturbation"] and task.perturbed_at_s is not None:
            events["perturbation"] = True
            rec.write_event(
                "perturbation", {"time_s": task.perturbed_at_s, "variation": variation}
            )
