"""``torchrun --nproc-per-node 2 -m tactar train``: two CPU processes (gloo) compute the
same training as one; the checkpoint they write matches the single-process one."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.conftest import REPO, kill_when, saved_run_state, tactar_command

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

ARGS = ["--tokenizer-epochs", "3", "--diffusion-epochs", "3", "--batch-size", "32",
        "--horizon", "16", "--latent-dim", "4", "--unet-dims", "16,32", "--json"]


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return torch.load(run / "policy.pt", weights_only=True)["state_dict"]


def test_two_processes_train_what_one_does(wipe_zarr: Path, tmp_path: Path) -> None:
    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.exists():
        torchrun = Path(shutil.which("torchrun") or "torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    one = subprocess.run([*tactar_command(), "train", str(wipe_zarr), "--out",
                          str(tmp_path / "one"), *ARGS], capture_output=True, text=True,
                         env=env, timeout=300)
    assert one.returncode == 0, one.stderr
    two = subprocess.run([str(torchrun), "--standalone", "--nproc-per-node", "2", "-m", "tactar",
                          "train", str(wipe_zarr), "--out", str(tmp_path / "two"), *ARGS],
                         capture_output=True, text=True, env=env, timeout=300)
    assert two.returncode == 0, two.stderr
    a, b = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    assert a.keys() == b.keys()
    for key in a:
        if a[key].dtype.is_floating_point:
            torch.testing.assert_close(b[key], a[key], rtol=1e-3, atol=1e-4, msg=key)
    ra = json.loads((tmp_path / "one" / "training.json").read_text())
    rb = json.loads((tmp_path / "two" / "training.json").read_text())
    assert rb["tokenizer_steps"] == ra["tokenizer_steps"] > 0
    assert rb["diffusion_loss"] == pytest.approx(ra["diffusion_loss"], rel=1e-3)
    meta = json.loads(torch.load(tmp_path / "two" / "policy.pt", weights_only=True)["meta"])
    assert meta["training"]["processes"] == 2
    # one line of results, from the first process only
    assert len([ln for ln in two.stdout.splitlines() if ln.startswith("{")]) == 1


def test_an_interrupted_training_resumes_where_it_stopped(wipe_zarr: Path,
                                                          tmp_path: Path) -> None:
    """Killed mid-run, the same command in the same folder goes on from RUN/resume.pt and
    ends with the checkpoint an uninterrupted run writes."""
    args = [*ARGS[:-1], "--tokenizer-epochs", "4", "--diffusion-epochs", "12",
            "--resume-every-s", "0"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    whole = subprocess.run([*tactar_command(), "train", str(wipe_zarr), "--out",
                            str(tmp_path / "whole"), *args], capture_output=True, text=True,
                           env=env, timeout=300)
    assert whole.returncode == 0, whole.stderr
    run = tmp_path / "cut"
    proc = subprocess.Popen([*tactar_command(), "train", str(wipe_zarr), "--out", str(run),
                             *args], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    # stage 1 done, stage 2 some epochs in (its optimizer state and learning rate saved)
    kill_when(proc, lambda: saved_run_state(run).get("stage") == "diffusion"
              and saved_run_state(run)["epoch"] >= 4)
    assert saved_run_state(run)["epoch"] < 12 and not (run / "training.json").exists()
    again = subprocess.run([*tactar_command(), "train", str(wipe_zarr), "--out", str(run),
                            *args], capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    assert "resuming" in again.stdout + again.stderr
    assert not (run / "resume.pt").exists()
    a, b = _weights(tmp_path / "whole"), _weights(run)
    for key in a:
        if a[key].dtype.is_floating_point:
            torch.testing.assert_close(b[key], a[key], rtol=1e-5, atol=1e-6, msg=key)
