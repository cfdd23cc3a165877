"""The simulator: Franka Panda arms with gel-pad grippers in MuJoCo, standing in for the
robot and its sensors when there is no hardware, and the place where policies are scored.

* :class:`SimRobot` implements :class:`tactar.robot.Robot` (one arm "main", or "left" and
  "right"): TCP targets in, TCP pose / wrench / gripper state out; ``step()`` for
  synchronous use, ``start()`` / ``close()`` for real time on a background thread.
* :class:`SimCamera` (wrist / external cameras) and :class:`SimTactileSensor` (GelSight Mini
  and MCTac pads) produce frames at their rates as the simulation advances.
* :mod:`tactar.sim.tasks`: peel, wipe and bimanual lift with scores, perturbations and
  scripted experts; :func:`run_sim` runs one episode headless (``tactar sim run``).

Offscreen rendering needs an OpenGL backend: without a display, ``MUJOCO_GL`` defaults to
``egl`` here (set ``MUJOCO_GL=osmesa`` for pure-software rendering).
"""

import os
from typing import Any

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # must happen before mujoco is first imported

from tactar.sim._camera import SimCamera
from tactar.sim._robot import SimRobot
from tactar.sim._run import SimEpisode, SimRunConfig, SimRunResult, open_episode, run_sim
from tactar.sim._safety import SafetyLimits, Workspace
from tactar.sim._scene import BIMANUAL, SINGLE_ARM, ArmMount, SceneSpec, build_model, scene_xml
from tactar.sim._tactile import SimTactileSensor, SimTactileSource, TactileSample
from tactar.sim._twin import KinematicTwin, TwinSampler


def view_task(*args: Any, **kwargs: Any) -> None:
    """Open the MuJoCo viewer on a task (needs a display); see :mod:`tactar.sim._view`."""
    from tactar.sim._view import view_task as view

    view(*args, **kwargs)


__all__ = [
    "BIMANUAL",
    "SINGLE_ARM",
    "ArmMount",
    "KinematicTwin",
    "SafetyLimits",
    "SceneSpec",
    "SimCamera",
    "SimEpisode",
    "SimRobot",
    "SimRunConfig",
    "SimRunResult",
    "SimTactileSensor",
    "SimTactileSource",
    "TactileSample",
    "TwinSampler",
    "Workspace",
    "build_model",
    "open_episode",
    "run_sim",
    "scene_xml",
    "view_task",
]
