"""``tactar eval``: a trained policy run back in the simulator, scored by the task.

The simulated pads give the same ground-truth marker flow the scripted demonstrations
were recorded with (``tactar record --sim``), the wrist cameras the same renders, and the
policy drives the arm through ``Robot`` like a teleoperator would (safety checks included).
The simulation waits for the policy (no latency in simulated time).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tactar.errors import ConfigError, InputError
from tactar.geometry import Transform
from tactar.policy._data import FeatureSpec
from tactar.policy._policy import RDPPolicy
from tactar.policy._runner import PolicyRunner, RunnerConfig, RunnerStats
from tactar.schema import Key, names_with


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation episodes.

    Attributes:
        checkpoint: ``policy.pt`` or the training folder.
        task: simulated task; None = the task the training data was recorded on.
        episodes: number of episodes; episode k uses seed ``seed + k`` for the scene and
            the diffusion's noise (unseen in training when the demonstrations used seeds
            below it; one seed's rollout is the same whichever episodes ran before it).
        seed: first seed.
        variation: "none", "before-contact" or "after-contact".
        seconds: simulated seconds per episode (None: the task's default).
        runner: chunk execution (execute_steps, latency_steps).
        device: torch device.
        progress: show a progress bar.
        record_dir: also record each rollout as an MCAP episode here (commands with
            ``source: policy``; viewable with ``tactar preview``, exportable like demos).
    """

    checkpoint: Path
    task: str | None = None
    episodes: int = 3
    seed: int = 1000
    variation: str = "none"
    seconds: float | None = None
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    device: str = "cpu"
    progress: bool = True
    record_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {self.episodes}")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ConfigError(f"--seconds must be a positive number, got {self.seconds}")


@dataclass
class EpisodeScore:
    seed: int
    score: float
    max_contact_force_n: float
    tcp_travel_m: float
    steps: int
    plans: int
    rejected_targets: int
    stopped: str | None = None
    recording: str | None = None


@dataclass
class EvalResult:
    """Per-episode scores and the policy's inference times (``to_dict()`` is ``--json``)."""

    task: str
    variation: str
    episodes: list[EpisodeScore]
    plan_ms_p50: float
    act_ms_p50: float
    plan_ms_p99: float = float("nan")
    act_ms_p99: float = float("nan")

    @property
    def mean_score(self) -> float:
        return float(np.mean([e.score for e in self.episodes]))

    @property
    def std_score(self) -> float:
        return float(np.std([e.score for e in self.episodes]))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["mean_score"] = self.mean_score
        d["std_score"] = self.std_score
        d["scores"] = [e.score for e in self.episodes]
        return d


class _SimReadings:
    """The simulated pads and cameras under the dataset's names."""

    def __init__(self, sensors: dict[str, Any], cameras: dict[str, Any], task: Any) -> None:
        self.sensors, self.cameras, self.task = sensors, cameras, task

    def marker_flow(self, sensor: str) -> NDArray[np.floating] | None:
        sample = self.sensors[sensor].latest
        return None if sample is None else sample.flow_px

    def camera_rgb(self, camera: str) -> NDArray[np.uint8] | None:
        frame = self.cameras[camera].read()
        return None if frame is None else np.ascontiguousarray(frame.image[:, :, ::-1])

    def object_pose(self, name: str) -> Transform | None:
        return self.task.object_poses().get(name)


def _training_task(policy: RDPPolicy) -> str | None:
    return policy.meta.training.get("task")


def evaluate_in_sim(config: EvalConfig) -> EvalResult:
    """Run ``config.episodes`` episodes and score them."""
    from tqdm import tqdm

    policy = RDPPolicy.load(config.checkpoint, device=config.device)
    task = config.task or _training_task(policy)
    if task is None:
        raise ConfigError("the checkpoint does not say its task: pass --task")
    f = policy.features
    scores: list[EpisodeScore] = []
    plan_ms: list[float] = []
    act_ms: list[float] = []
    for k in tqdm(range(config.episodes), desc=f"eval {task}", unit="episode",
                  disable=not config.progress):
        seed = config.seed + k
        with _policy_episode(task, f, variation=config.variation, seed=seed) as ep:
            sensors, cameras = _scene_streams(ep, f, task)
            policy.reset()
            policy.generator.manual_seed(seed)  # one seed, one rollout, whatever ran before
            readings = _SimReadings(sensors, cameras, ep.task)
            score, stats = _run_episode(ep, policy, readings, config, seed)
            scores.append(score)
            plan_ms += stats.plan_ms
            act_ms += stats.act_ms
    return EvalResult(task=task, variation=config.variation, episodes=scores,
                      plan_ms_p50=_percentile(plan_ms, 50), act_ms_p50=_percentile(act_ms, 50),
                      plan_ms_p99=_percentile(plan_ms, 99), act_ms_p99=_percentile(act_ms, 99))


def _scene_streams(ep: Any, f: FeatureSpec, task: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The episode's pads and cameras by recorded name; an error naming what the policy
    observes and the scene lacks."""
    from tactar.record import stream_names

    sensors, cameras = stream_names(ep)
    absent = [s for s in f.sensors if s not in sensors]
    absent += [c for c in names_with(f.cameras, Key.IMAGE) if c not in cameras]
    absent += [f"arm {a}" for a in f.arms if a not in ep.robot.arm_names]
    poses = ep.task.object_poses()
    absent += [f"tracked {o}" for o in f.objects if o not in poses]
    if absent:
        raise InputError(f"the {task} scene has no {', '.join(absent)} "
                         "that the policy observes")
    return sensors, cameras


def _policy_episode(task: str, f: FeatureSpec, *, variation: str = "none", seed: int = 0,
                    ) -> Any:
    """A simulated episode with the pads' marker flow and the cameras a policy observing
    ``f`` reads (the renders the demonstrations were recorded with)."""
    import tactar.sim  # noqa: F401  - sets MUJOCO_GL before mujoco loads
    from tactar.sim import open_episode

    return open_episode(task, variation=variation, seed=seed, tactile=bool(f.sensors),
                        tactile_images=False, cameras=bool(f.cameras), camera_size=(320, 240),
                        camera_fps=30.0)


def check_scene(task: str, features: FeatureSpec) -> None:
    """Stop before training when rollouts of ``task`` could not feed a policy that observes
    ``features`` (a dataset from another rig, or another task's)."""
    with _policy_episode(task, features) as ep:
        _scene_streams(ep, features, task)


class _PolicyDriver:
    """Steps the runner at the policy rate and keeps the episode's force and travel."""

    def __init__(self, ep: Any, runner: PolicyRunner) -> None:
        self.ep, self.runner = ep, runner
        self.period_ns = round(1e9 / runner.policy.features.rate_hz)
        self.next_ns = ep.robot.time_ns
        self.max_force = self.travel = 0.0
        self.last = {a: ep.robot.get_state(a).T_world_tcp.position.copy()
                     for a in ep.robot.arm_names}

    def __call__(self, tick: int) -> None:
        robot = self.ep.robot
        forces = {arm: robot.contact_force_n(arm) for arm in robot.arm_names}
        self.max_force = max(self.max_force, *forces.values())
        self.runner.guard(forces)  # the safety stop at the control rate, not the policy's
        if robot.time_ns >= self.next_ns:
            self.next_ns += self.period_ns
            self.runner.step()
        for arm in robot.arm_names:
            p = robot.get_state(arm).T_world_tcp.position
            self.travel += float(np.linalg.norm(p - self.last[arm]))
            self.last[arm] = p.copy()


def _run_episode(ep: Any, policy: RDPPolicy, readings: _SimReadings, config: EvalConfig,
                 seed: int) -> tuple[EpisodeScore, RunnerStats]:
    from tactar.record import RecordingRobot, record_loop, sim_recorder

    task = ep.task
    seconds = config.seconds if config.seconds is not None else task.default_seconds
    recording = None
    if config.record_dir is None:
        runner = PolicyRunner(policy, ep.robot, readings, config.runner)
        drive = _PolicyDriver(ep, runner)
        for tick in range(max(1, round(seconds / ep.robot.control_dt_s))):
            drive(tick)
            ep.robot.step()
    else:
        with sim_recorder(ep, Path(config.record_dir), task.name) as rec:
            rec.start_episode(metadata={
                "source": "sim", "policy": str(config.checkpoint), "variation": config.variation,
                "seed": seed, "robot": {"arms": list(ep.robot.arm_names)},
            })
            runner = PolicyRunner(policy, RecordingRobot(ep.robot, rec, source="policy"),
                                  readings, config.runner)
            drive = _PolicyDriver(ep, runner)
            record_loop(ep, rec, seconds=seconds, drive=drive, variation=config.variation)
            score = float(task.score())
            info = rec.stop_episode("success" if score >= 1.0 else "failure", score=score,
                                    notes=f"policy rollout, stopped: {runner.stopped}")
            recording = str(info.path) if info is not None else None
    s = runner.stats
    return EpisodeScore(seed=seed, score=float(task.score()),
                        max_contact_force_n=round(drive.max_force, 3),
                        tcp_travel_m=round(drive.travel, 4), steps=s.steps, plans=s.plans,
                        rejected_targets=s.rejected_targets, stopped=runner.stopped,
                        recording=recording), s


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")
