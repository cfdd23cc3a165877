"""``tactar sim view``: a task in the interactive MuJoCo viewer, in real time."""

from __future__ import annotations

import os
import time

from tactar.errors import ConfigError
from tactar.sim._robot import SimRobot
from tactar.sim.tasks import make_task
from tactar.sim.tasks._base import EXPERT_HZ


def view_task(
    task_name: str,
    *,
    variation: str = "none",
    scripted: bool = True,
    seed: int = 0,
    cup: str = "soft",
) -> None:
    """Run ``task_name`` in the passive viewer until its window is closed."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise ConfigError(
            "the viewer needs a display (DISPLAY is not set); use `tactar sim run` headless"
        )
    import mujoco.viewer

    options = {"cup": cup} if task_name == "lift" else {}
    task = make_task(task_name, variation=variation, seed=seed, **options)
    robot = SimRobot(task.scene(), seed=seed)
    task.attach(robot)
    robot.connect()
    expert = task.expert(robot) if scripted else None
    every = max(1, round(1.0 / (EXPERT_HZ * robot.control_dt_s)))
    with mujoco.viewer.launch_passive(robot.model, robot.data) as viewer:
        k = 0
        t_wall0 = time.perf_counter()
        while viewer.is_running():
            if expert is not None and k % every == 0:
                try:
                    next(expert)
                except StopIteration:
                    expert = None
            with viewer.lock():
                robot.step()
            k += 1
            if k % every == 0:
                viewer.sync()
                lag = robot.time_s - (time.perf_counter() - t_wall0)
                if lag > 0:
                    time.sleep(lag)
    robot.close()
