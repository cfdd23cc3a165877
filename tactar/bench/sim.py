"""Simulator benchmark: real-time factor, tactile synthesis time, scripted expert scores.

Figures (issue "Simulator"), on one core:

* one arm, two tactile pads with images (GelSight Mini 25 fps, MCTac 30 fps), TCP wrench,
  physics 500 Hz + IK, wrist camera 320x240 at 10 fps: >= 2x real time;
  the same without camera rendering: >= 4x;
* tactile field + image synthesis <= 2 ms per frame per sensor (in contact);
* the scripted expert scores >= 0.8 on every task without perturbation.

Real-time factors are given on wall-clock time and on process CPU time (the latter is what
a free core gives when the machine is shared with other work).

The real-time runs are the scripted wiping task (grasp, approach, sliding contact), so
contacts, the wrench and the gel fields are all exercised.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from tactar.bench._result import BenchResult, print_result
from tactar.bench._util import Figure, machine_reference_us, pin_one_core
from tactar.sim import SimRobot, SimRunConfig, SimTactileSensor, run_sim
from tactar.sim.tasks import EXPERT_HZ, VARIATIONS, make_task


def _tactile_timing(frames: int = 200) -> dict[str, tuple[float, float]]:
    """Median and p99 ms of one sensor frame (field + image) during wiping contact."""
    task = make_task("wipe")
    robot = SimRobot(task.scene())
    task.attach(robot)
    robot.connect()
    expert = task.expert(robot)
    every = round(1.0 / (EXPERT_HZ * robot.control_dt_s))
    sensors = [SimTactileSensor(robot, "main", side) for side in "ab"]
    for k in range(round(5.5 / robot.control_dt_s)):  # into the sliding contact
        if k % every == 0:
            next(expert)
        robot.step()
    out = {}
    for s in sensors:
        times = []
        for _ in range(frames):
            t0 = time.perf_counter_ns()
            s.sample()
            times.append(time.perf_counter_ns() - t0)
        a = np.asarray(times) / 1e6
        out[s.profile.name] = (float(np.median(a)), float(np.percentile(a, 99)))
    return out


def run(*, seconds: float = 8.0, all_variations: bool = False) -> BenchResult:
    """Measure the simulator figures (one core).

    Args:
        seconds: simulated seconds of each real-time-factor run.
        all_variations: also score the experts under both perturbations (slower).
    """
    pinned = pin_one_core()
    reference_us = machine_reference_us()  # before the load: how fast this machine is now
    figures: list[Figure] = []
    results: dict[str, Any] = {"pinned": pinned}

    common: dict[str, Any] = {"task": "wipe", "scripted": True, "seconds": seconds}
    with_cam = run_sim(
        SimRunConfig(**common, cameras=True, camera_fps=10.0, camera_size=(320, 240))
    )
    no_cam = run_sim(SimRunConfig(**common, cameras=False))
    bare = run_sim(SimRunConfig(**common, cameras=False, tactile=False))
    results["rtf"] = {
        "with_camera": with_cam.real_time_factor,
        "without_camera": no_cam.real_time_factor,
        "physics_ik_wrench_only": bare.real_time_factor,
        "cpu_with_camera": with_cam.cpu_real_time_factor,
        "cpu_without_camera": no_cam.cpu_real_time_factor,
        "cpu_physics_ik_wrench_only": bare.cpu_real_time_factor,
        "tactile_frames": no_cam.tactile_frames,
        "camera_frames": with_cam.camera_frames,
    }
    figures.append(
        Figure(
            "real-time factor, 1 arm + 2 pads + wrist camera",
            with_cam.real_time_factor,
            2.0,
            "x",
            higher=True,
        )
    )
    figures.append(
        Figure(
            "real-time factor, 1 arm + 2 pads, no camera",
            no_cam.real_time_factor,
            4.0,
            "x",
            higher=True,
        )
    )

    for label, run, target in (("+ wrist camera", with_cam, 2.0), ("no camera", no_cam, 4.0)):
        figures.append(
            Figure(
                f"real-time factor on CPU time, 1 arm + 2 pads, {label}",
                run.cpu_real_time_factor,
                target,
                "x",
                higher=True,
            )
        )

    timing = _tactile_timing()
    results["tactile_ms"] = timing
    for name, (median, p99) in timing.items():
        figures.append(Figure(f"tactile field + image, {name} (median)", median, 2.0, "ms"))
        results.setdefault("tactile_p99_ms", {})[name] = p99

    variations = VARIATIONS if all_variations else ("none",)
    scores: dict[str, dict[str, float]] = {}
    for task in ("peel", "wipe", "lift"):
        for variation in variations:
            r = run_sim(
                SimRunConfig(
                    task=task,
                    variation=variation,
                    scripted=True,
                    seed=0,
                    cameras=False,
                    tactile=False,
                )
            )
            scores.setdefault(task, {})[variation] = r.score
        figures.append(
            Figure(
                f"scripted expert score, {task} (no perturbation)",
                scores[task]["none"],
                0.8,
                "",
                higher=True,
            )
        )
    results["expert_scores"] = scores

    notes = [
        f"physics + IK + wrench only: {bare.real_time_factor:.1f}x real time; "
        "tactile p99 " + ", ".join(f"{k} {v:.2f} ms" for k, v in results["tactile_p99_ms"].items())
    ]
    if all_variations:
        for task, by_var in scores.items():
            notes.append(f"{task}: " + ", ".join(f"{v} {s:.2f}" for v, s in by_var.items()))
    results["cpu_count"] = os.cpu_count()
    return BenchResult(
        title=(
            f"simulator benchmark: scripted wipe, 1 arm + 2 tactile pads, {seconds:g} simulated "
            "s per run; expert scores on peel, wipe, lift"
            f"{' (all variations)' if all_variations else ''}; one core ({pinned}) of "
            f"{os.cpu_count()} cores"
        ),
        figures=figures,
        notes=notes,
        data=results,
        reference_us=reference_us,
    )


if __name__ == "__main__":
    print_result(run(all_variations=True), as_json=False)
