"""The slow policy in its own process: the same plans as in-process, failures reported."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tactar.policy import Observation, PlannerError, PlannerProcess, RDPPolicy, TrainResult
from tactar.policy._data import load_replay

pytest.importorskip("torch")


def _window(replay, policy: RDPPolicy, rows: list[int]) -> list[Observation]:
    keys = {*policy.features.proprio, *policy.features.feedback}
    return [Observation({k: np.asarray(replay.data[k][r]) for k in keys}) for r in rows]


def _answer(planner: PlannerProcess, timeout_s: float = 60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        result = planner.poll()
        if result is not None:
            return result
        time.sleep(0.01)
    raise AssertionError("the planner did not answer")


def test_the_planner_process_samples_what_the_policy_samples(trained: TrainResult,
                                                             wipe_zarr: Path) -> None:
    policy = RDPPolicy.load(trained.checkpoint, seed=7)
    replay = load_replay(wipe_zarr)
    windows = [_window(replay, policy, [r, r + 2]) for r in (10, 60)]
    planner = PlannerProcess(trained.checkpoint, seed=7)
    planner.start()
    try:
        for i, window in enumerate(windows):
            assert planner.submit(window, tag=("plan", i))
            assert not planner.submit(window), "a second window while one is in flight"
            result = _answer(planner)
            assert result.tag == ("plan", i) and not planner.busy and result.ms > 0
            # the same seed and the same windows in order: the very latents of this process
            np.testing.assert_allclose(result.latent, policy.sample_latent(window),
                                       rtol=1e-5, atol=1e-6)
            local = policy.preview(policy.plan_from(result.latent, window))
            np.testing.assert_allclose(result.preview["main"], local["main"], atol=1e-6)
            # the preview starts where the window's newest TCP is (one step of motion away)
            tcp = np.asarray(window[-1].values["main_robot_tcp_pose"])[:3]
            assert np.linalg.norm(result.preview["main"][0] - tcp) < 0.02
    finally:
        planner.close()
    assert planner.pid is None


def test_a_planner_that_cannot_load_or_dies_is_an_error(trained: TrainResult,
                                                        tmp_path: Path) -> None:
    bad = tmp_path / "policy.pt"
    bad.write_bytes(b"not a checkpoint")
    planner = PlannerProcess(bad)
    planner.start()
    try:
        with pytest.raises(PlannerError, match=r"slow policy failed|gone|died"):
            _answer(planner)
    finally:
        planner.close()

    planner = PlannerProcess(trained.checkpoint)
    planner.start()
    try:
        pid = planner.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(PlannerError, match=r"died|gone"):
            _answer(planner, timeout_s=10)
    finally:
        planner.close()
