"""``tactar train --select-rollouts N``: every few stage-2 epochs the averaged weights run N
episodes of the task in the simulator, and the checkpoint keeps the weights that scored best
(diffusion_policy's checkpoint choice by rollout score)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
import torch

from tactar.policy import choose_checked
from tests.conftest import REPO, kill_when, saved_run_state, tactar_command

ARGS = ["--tokenizer-epochs", "3", "--diffusion-epochs", "5", "--batch-size", "32",
        "--horizon", "16", "--latent-dim", "4", "--unet-dims", "16,32", "--no-objects",
        "--select-rollouts", "2", "--select-every", "2", "--json"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def _tactar(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*tactar_command(), *args], capture_output=True, text=True, env=ENV,
                          timeout=400)


def _summary(p: subprocess.CompletedProcess[str]) -> dict:
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_checkpoint_holds_the_weights_the_rollouts_chose(wipe_zarr: Path,
                                                             tmp_path: Path) -> None:
    from tactar.policy import load_checkpoint

    run = tmp_path / "run"
    p = _tactar("train", str(wipe_zarr), "--out", str(run), *ARGS)
    assert p.returncode == 0, p.stderr
    summary = _summary(p)
    checks = summary["rollout_checks"]
    assert [c["epoch"] for c in checks] == [2, 4, 5]  # every 2 epochs and the last
    assert all(len(c["scores"]) == len(c["travel_m"]) == 2 for c in checks)
    # the weights differ between checks, so the arm goes other ways
    assert len({tuple(c["travel_m"]) for c in checks}) == 3, checks
    kept = checks[choose_checked(checks)]
    assert summary["selected_epoch"] == kept["epoch"]
    assert load_checkpoint(run)[1].training["selected_epoch"] == kept["epoch"]
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("rollout check")]
    assert len(lines) == 3 and "<- kept" in lines[checks.index(kept)]
    # the checkpoint is the kept weights: run again on the check's seeds, the same rollouts
    e = _tactar("eval", str(run), "--episodes", "2", "--seed", "500", "--json")
    assert e.returncode == 0, e.stderr
    again = _summary(e)
    assert again["scores"] == pytest.approx(kept["scores"], abs=1e-4)
    assert [ep["tcp_travel_m"] for ep in again["episodes"]] == pytest.approx(
        kept["travel_m"], abs=1e-4)
    assert not (run / "rollout-check.pt").exists() and not (run / "resume.pt").exists()


def test_the_best_check_wins_the_later_on_a_tie() -> None:
    def c(score: float) -> dict[str, float]:
        return {"mean_score": score}

    assert choose_checked([c(0.2), c(0.9), c(0.4)]) == 1
    assert choose_checked([c(0.0), c(0.0), c(0.0)]) == 2  # nothing better: the last weights
    assert choose_checked([c(0.6), c(0.8), c(0.8), c(0.1)]) == 2
    with pytest.raises(ValueError):
        choose_checked([])


@pytest.mark.parametrize("case", ["task", "scene", "variation", "episodes", "every"])
def test_checks_that_cannot_run_are_one_line_before_training(wipe_zarr: Path, tmp_path: Path,
                                                              case: str) -> None:
    extra, expected = {
        "task": (["--select-task", "juggle"], "'juggle' is not a simulated task"),
        # lift's scene has no gel pads and no arm called main: its rollouts cannot feed it
        "scene": (["--select-task", "lift"], "the lift scene has no main_gelsight_mini"),
        "variation": (["--select-variation", "sideways"], "unknown --select-variation"),
        "episodes": (["--select-rollouts", "-1"], "--select-rollouts must be >= 0"),
        "every": (["--select-every", "0"], "--select-every must be >= 1"),
    }[case]
    run = tmp_path / "run"
    p = _tactar("train", str(wipe_zarr), "--out", str(run), *ARGS, *extra)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and expected in lines[0], p.stderr
    assert "stage 1" not in p.stderr and not (run / "policy.pt").exists()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_run_killed_after_a_check_resumes_with_it(wipe_zarr: Path, tmp_path: Path) -> None:
    """Killed after its first rollout check was saved, the same command goes on from there
    with that check (not run again) and ends as an uninterrupted run does."""
    extra = ["--resume-every-s", "0"]
    whole = _tactar("train", str(wipe_zarr), "--out", str(tmp_path / "whole"), *ARGS, *extra)
    assert whole.returncode == 0, whole.stderr
    run = tmp_path / "cut"
    proc = subprocess.Popen([*tactar_command(), "train", str(wipe_zarr), "--out", str(run),
                             *ARGS, *extra], env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    kill_when(proc, lambda: bool(saved_run_state(run).get("checks")), timeout_s=300)
    saved = saved_run_state(run)["checks"]
    assert [c["epoch"] for c in saved] == [2] and not (run / "training.json").exists()
    again = _tactar("train", str(wipe_zarr), "--out", str(run), *ARGS, *extra)
    assert again.returncode == 0, again.stderr
    assert "resuming" in again.stdout + again.stderr
    assert again.stderr.count("rollout check, epoch") == 2  # epochs 4 and 5 only
    a, b = _summary(whole), _summary(again)
    assert [c["epoch"] for c in b["rollout_checks"]] == [2, 4, 5]
    assert b["rollout_checks"][0] == saved[0]  # carried over, as it was scored
    assert b["selected_epoch"] == b["rollout_checks"][choose_checked(b["rollout_checks"])
                                                      ]["epoch"]
    if b["selected_epoch"] == a["selected_epoch"]:  # the same weights kept: the same weights
        wa = torch.load(tmp_path / "whole" / "policy.pt", weights_only=True)["state_dict"]
        wb = torch.load(run / "policy.pt", weights_only=True)["state_dict"]
        for key in wa:
            if wa[key].dtype.is_floating_point:
                torch.testing.assert_close(wb[key], wa[key], rtol=1e-4, atol=1e-5, msg=key)
