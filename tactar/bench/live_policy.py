"""Benchmark of a policy on the live rig (``tactar serve --policy RUN``): the real server with
its default simulated rig for the policy's task (both pads, no cameras), the policy driving
the arm, no controller.

Figures: the fast loop's period error p99 while the slow policy plans (target 2 ms on 2
cores) and while it does not, and the slow policy's time per plan. Nothing else loads the
machine: the server, the simulator, the pad worker and the policy share its cores.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from tactar.bench._result import BenchResult
from tactar.bench._util import Figure, machine_reference_us

TARGET_JITTER_P99_MS = 2.0
STARTUP_TIMEOUT_S = 120.0


def run(checkpoint: Path, *, task: str | None = None, seconds: float = 20.0,
        max_force_n: float | None = 60.0) -> BenchResult:
    """``max_force_n``: the policy's contact-force stop, serve's
    ``policy_max_force_n`` (None: none). A stop ends the measurement early (the arm holds),
    so a policy that presses harder than this measures few steps; the simulated rig has
    nobody near it."""
    from tactar.policy import RDPPolicy
    from tactar.server import ServerThread, ServeSettings, build_rig

    reference_us = machine_reference_us()
    run_dir = Path(checkpoint)
    policy = RDPPolicy.load(run_dir)  # a RUN folder or its policy.pt
    task = task or policy.meta.training.get("task") or "wipe"
    with tempfile.TemporaryDirectory(prefix="tactar-bench-policy-") as tmp:
        settings = ServeSettings(
            host="127.0.0.1", port=0, tls=False, token="bench-live-policy-token",
            sim=True, sim_cameras=False, task=task, policy=run_dir, record=False,
            policy_max_force_n=max_force_n,
            calibration_dir=Path(tmp) / "calibration", config_dir=Path(tmp) / "config",
            log_level="error")
        with ServerThread(settings, rig=build_rig(settings)) as srv:
            live = srv.core.policy
            assert live is not None
            # the measured window starts at the first fast step: the planner's process
            # imports torch and loads the checkpoint first (seconds on a slow machine)
            t0 = time.monotonic()
            while (not live.stats.steps and not live.stopped
                   and time.monotonic() - t0 < STARTUP_TIMEOUT_S):
                time.sleep(0.05)
            startup_s = time.monotonic() - t0
            time.sleep(seconds)
            stats, stopped = live.stats, live.stopped
            plan_ms = list(stats.plan_ms)
            planning = stats.jitter_p99_ms(while_planning=True)
            idle = stats.jitter_p99_ms(while_planning=False)
            share = float(np.mean(stats.planning_steps)) if stats.planning_steps else 0.0
            steps, plans, rate = stats.steps, stats.plans, stats.plan_rate_hz()
            realtime = live.realtime
    figures = [
        Figure("fast loop period error p99, while the slow policy plans", planning,
               TARGET_JITTER_P99_MS, "ms"),
        Figure("fast loop period error p99, while it does not", idle,
               TARGET_JITTER_P99_MS, "ms"),
    ]
    notes = [
        f"{steps} fast steps at {policy.features.rate_hz:g} Hz, {plans} plans "
        f"({rate:.2f} plans/s), slow policy p50 {np.median(plan_ms):.1f} ms per plan; "
        f"{share:.0%} of the steps ran while a plan was being sampled",
        f"the first fast step came {startup_s:.1f} s after the server started",
        f"policy stopped: {stopped}" if stopped else "the policy ran to the end",
        ("the fast loop ran with real-time priority (SCHED_FIFO)" if realtime else
         "the fast loop ran WITHOUT real-time priority (not permitted here): expect a few ms"),
        "the slow policy sampled in its own process (niceness 10)",
    ]
    return BenchResult(
        title=(f"live policy benchmark: tactar serve --task {task} --policy {checkpoint} "
               f"(both pads, no cameras, no controller) for {seconds:g} s from its first step; "
               f"{os.cpu_count()} cores"),
        figures=figures, notes=notes,
        data={"task": task, "seconds": seconds, "startup_s": startup_s, "steps": steps,
              "plans": plans, "plan_ms": plan_ms, "jitter_p99_planning_ms": planning,
              "jitter_p99_idle_ms": idle, "stopped": stopped, "max_force_n": max_force_n,
              "realtime": realtime,
              "cpu_count": os.cpu_count()},
        reference_us=reference_us,
    )
