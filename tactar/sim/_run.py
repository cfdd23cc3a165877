"""Run one task episode headless: the function behind ``tactar sim run``."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tactar.errors import ConfigError
from tactar.sim._camera import SimCamera
from tactar.sim._robot import SimRobot
from tactar.sim._tactile import SimTactileSensor
from tactar.sim.tasks import VARIATIONS, make_task
from tactar.sim.tasks._base import EXPERT_HZ, SimTask


@dataclass(frozen=True)
class SimRunConfig:
    """One headless episode.

    Attributes:
        task: "wipe", "peel" or "lift".
        variation: "none", "before-contact" or "after-contact".
        scripted: drive the arms with the task's scripted expert (else they hold still).
        seconds: simulated duration; None = the task's default.
        seed: seeds the object pose, perturbations and sensor noise.
        tactile: simulate the gel pads (ground-truth marker field at the sensor rate).
        tactile_images: also render the pads' marker images.
        cameras: render the wrist cameras (and the external camera of the bimanual scene).
        camera_fps: simulated camera frame rate.
        camera_size: (width, height) of camera images in px.
        cup: lift only: "soft" or "hard" paper cup.
    """

    task: str = "wipe"
    variation: str = "none"
    scripted: bool = False
    seconds: float | None = None
    seed: int = 0
    tactile: bool = True
    tactile_images: bool = True
    cameras: bool = True
    camera_fps: float = 10.0
    camera_size: tuple[int, int] = (160, 120)
    cup: str = "soft"


@dataclass
class SimRunResult:
    """Summary of an episode (``to_dict()`` is the ``--json`` line).

    ``real_time_factor`` is simulated / wall-clock seconds; ``cpu_real_time_factor`` is
    simulated / process CPU seconds (what one free core would give on a shared machine).
    """

    task: str
    variation: str
    seed: int
    scripted: bool
    sim_seconds: float
    wall_seconds: float
    real_time_factor: float
    cpu_real_time_factor: float
    score: float
    max_contact_force_n: float
    max_tool_contact_force_n: float
    tactile_frames: dict[str, int] = field(default_factory=dict)
    camera_frames: dict[str, int] = field(default_factory=dict)
    first_contact_s: float | None = None
    perturbed_at_s: float | None = None
    unstable_steps: int = 0
    task_info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_sim(config: SimRunConfig) -> SimRunResult:
    """Build the task's scene, run it for ``config.seconds`` and score it."""
    if config.variation not in VARIATIONS:
        raise ConfigError(
            f"unknown variation {config.variation!r}; use one of {', '.join(VARIATIONS)}"
        )
    if config.seconds is not None and not (np.isfinite(config.seconds) and config.seconds > 0):
        raise ConfigError(f"--seconds must be a positive number, got {config.seconds}")
    options = {"cup": config.cup} if config.task == "lift" else {}
    with open_episode(
        config.task,
        variation=config.variation,
        seed=config.seed,
        tactile=config.tactile,
        tactile_images=config.tactile_images,
        cameras=config.cameras,
        camera_size=config.camera_size,
        camera_fps=config.camera_fps,
        **options,
    ) as ep:
        return _run_loop(config, ep.task, ep.robot, ep.sensors, ep.cameras)


@dataclass(frozen=True)
class SimEpisode:
    """A task scene with its robot, gel pads and cameras, open for one episode."""

    task: SimTask
    robot: SimRobot
    sensors: list[SimTactileSensor]
    cameras: list[SimCamera]


@contextlib.contextmanager
def open_episode(
    task_name: str,
    *,
    variation: str = "none",
    seed: int = 0,
    tactile: bool = True,
    tactile_images: bool = True,
    cameras: bool = True,
    camera_size: tuple[int, int] = (160, 120),
    camera_fps: float = 10.0,
    **task_options: Any,
) -> Iterator[SimEpisode]:
    """Build the task's scene, connect the robot, attach pads and open cameras; close all.

    Pads: two per arm (finger a: GelSight Mini, b: MCTac); cameras: each arm's wrist camera
    and the external camera where the scene has one.
    """
    task = make_task(task_name, variation=variation, seed=seed, **task_options)
    robot = SimRobot(task.scene(), seed=seed)
    task.attach(robot)
    robot.connect()
    ep = SimEpisode(task=task, robot=robot, sensors=[], cameras=[])
    try:
        if tactile:
            for arm in robot.arm_names:
                for k, side in enumerate("ab"):
                    s = SimTactileSensor(
                        robot, arm, side, render_images=tactile_images, seed=seed * 16 + k
                    )
                    s.attach()
                    ep.sensors.append(s)
        if cameras:
            w, h = camera_size
            names = [f"{a}/wrist" for a in robot.arm_names]
            if robot.scene.external_camera:
                names.append("external")
            for name in names:
                cam = SimCamera(robot, name, width=w, height=h, fps=camera_fps)
                cam.open()
                ep.cameras.append(cam)
        yield ep
    finally:
        for cam in ep.cameras:
            cam.close()
        for s in ep.sensors:
            s.detach()
        robot.close()


def _run_loop(
    config: SimRunConfig,
    task: SimTask,
    robot: SimRobot,
    sensors: list[SimTactileSensor],
    cameras: list[SimCamera],
) -> SimRunResult:
    seconds = config.seconds if config.seconds is not None else task.default_seconds
    n_ticks = max(1, round(seconds / robot.control_dt_s))
    every = max(1, round(1.0 / (EXPERT_HZ * robot.control_dt_s)))
    expert = task.expert(robot) if config.scripted else None
    max_force = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    t_first = 0.0
    for k in range(n_ticks):
        if k == 1:  # the first tick creates the renderers' GL contexts: not steady state
            t0, c0, t_first = time.perf_counter(), time.process_time(), robot.time_s
        if expert is not None and k % every == 0:
            try:
                next(expert)
            except StopIteration:
                expert = None
        robot.step()
        for arm in robot.arm_names:
            max_force = max(max_force, robot.contact_force_n(arm))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    timed_s = robot.time_s - t_first
    return SimRunResult(
        task=task.name,
        variation=config.variation,
        seed=config.seed,
        scripted=config.scripted,
        sim_seconds=round(robot.time_s, 4),
        wall_seconds=round(wall, 4),
        real_time_factor=round(timed_s / max(wall, 1e-9), 3),
        cpu_real_time_factor=round(timed_s / max(cpu, 1e-9), 3),
        score=float(task.score()),
        max_contact_force_n=round(max_force, 3),
        max_tool_contact_force_n=round(task.max_contact_force_n, 3),
        tactile_frames={s.name: s.frame_count for s in sensors},
        camera_frames={c.name: c.frame_count for c in cameras},
        first_contact_s=task.first_contact_s,
        perturbed_at_s=task.perturbed_at_s,
        unstable_steps=robot.unstable_steps,
        task_info=task.info(),
    )
