"""``tactar train --tokenizer-candidates N``: stage 1 trains N tokenizers, probes how each
decoder answers a lost contact (the probe of ``tactar bench feedback``) and keeps one that
presses on; the checkpoint holds exactly the one chosen."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from tests.conftest import REPO, kill_when, tactar_command

ARGS = ["--tokenizer-epochs", "6", "--diffusion-epochs", "2", "--batch-size", "32",
        "--horizon", "16", "--latent-dim", "4", "--unet-dims", "16,32", "--no-objects",
        "--json"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def _train(data: Path, run: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*tactar_command(), "train", str(data), "--out", str(run), *ARGS,
                           *extra], capture_output=True, text=True, env=ENV, timeout=300)


def test_the_checkpoint_holds_the_candidate_the_probe_chose(wipe_zarr: Path,
                                                            tmp_path: Path) -> None:
    from tactar.policy import choose_tokenizer, feedback_response, load_checkpoint

    run = tmp_path / "run"
    p = _train(wipe_zarr, run, "--tokenizer-candidates", "3")
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    selection = summary["tokenizer_selection"]
    assert [c["candidate"] for c in selection] == [0, 1, 2]
    assert [c["chosen"] for c in selection].count(True) == 1
    chosen = next(c["candidate"] for c in selection if c["chosen"])
    assert chosen == choose_tokenizer(selection)
    # other initialisations and batch orders: other decoders, answering differently
    assert len({c["lost_contact_mm"] for c in selection}) == 3, selection
    assert all(c["windows"] > 20 and c["l1_on"] == "held out" for c in selection)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("tokenizer candidate")]
    assert len(lines) == 3 and "<- chosen" in lines[chosen]
    # the checkpoint's decoder is the chosen one: probed again from the file, the same answer
    again = feedback_response(run, wipe_zarr)
    assert again.lost_contact_mm == pytest.approx(selection[chosen]["lost_contact_mm"],
                                                  abs=2e-3)
    _, meta = load_checkpoint(run)
    assert meta.training["tokenizer_candidate"] == chosen
    assert not list(run.glob("tokenizer-candidate-*")) and not (run / "resume.pt").exists()
    # one candidate is a plain training: no selection, and the tokenizer of candidate 0
    one = _train(wipe_zarr, tmp_path / "one")
    assert one.returncode == 0, one.stderr
    one_summary = json.loads(one.stdout.strip().splitlines()[-1])
    assert one_summary["tokenizer_selection"] == []
    assert one_summary["tokenizer_steps"] * 3 == summary["tokenizer_steps"]


def test_the_choice_puts_reactivity_before_accuracy() -> None:
    from tactar.policy import choose_tokenizer

    def c(mm: float, l1: float) -> dict[str, float]:
        return {"lost_contact_mm": mm, "l1": l1}

    # the most accurate retracts: the more accurate of those that press on wins
    assert choose_tokenizer([c(+12.0, 0.01), c(-3.0, 0.05), c(-20.0, 0.03)]) == 2
    assert choose_tokenizer([c(-1.0, 0.02), c(-9.0, 0.04)]) == 0
    # all retract: the one that retracts least
    assert choose_tokenizer([c(+30.0, 0.01), c(+2.0, 0.09), c(+8.0, 0.02)]) == 1
    with pytest.raises(ValueError):
        choose_tokenizer([])


@pytest.mark.parametrize("case", ["dp", "symmetric", "absolute", "no wrench", "init"])
def test_what_the_probe_cannot_choose_is_one_line_before_training(
        wipe_zarr: Path, tmp_path: Path, trained, case: str) -> None:
    data, extra = wipe_zarr, {"dp": ["--policy", "dp"], "symmetric": ["--tokenizer", "symmetric"],
                              "absolute": ["--trajectory", "absolute"], "no wrench": [],
                              "init": ["--init", str(trained.checkpoint.parent)]}[case]
    if case == "no wrench":
        data = tmp_path / "no-wrench.zarr"
        shutil.copytree(wipe_zarr, data)
        shutil.rmtree(data / "data" / "main_robot_tcp_wrench")
    run = tmp_path / "run"
    p = _train(data, run, "--tokenizer-candidates", "2", *extra)
    expected = {"dp": "Diffusion Policy has no fast policy", "symmetric": "reads no feedback",
                "absolute": "relative to the TCP",
                "no wrench": "no main_robot_tcp_wrench", "init": "--init fine-tunes"}[case]
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and expected in lines[0], p.stderr
    assert "candidates" in lines[0] and "stage 1" not in p.stderr
    assert not (run / "policy.pt").exists()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_run_killed_between_candidates_resumes_to_the_same_choice(
        wipe_zarr: Path, tmp_path: Path) -> None:
    """Killed while the second candidate trains, the same command goes on from it (the first
    one's weights wait on disk) and ends with the checkpoint an uninterrupted run writes."""
    extra = ["--tokenizer-candidates", "2", "--resume-every-s", "0"]
    whole = _train(wipe_zarr, tmp_path / "whole", *extra)
    assert whole.returncode == 0, whole.stderr
    run = tmp_path / "cut"
    proc = subprocess.Popen([*tactar_command(), "train", str(wipe_zarr), "--out", str(run),
                             *ARGS, *extra], env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    # the first candidate trained and probed, the second under way
    kill_when(proc, lambda: (run / "tokenizer-candidate-0.pt").is_file())
    assert (run / "tokenizer-candidate-0.pt").is_file() and not (run / "policy.pt").exists()
    again = _train(wipe_zarr, run, *extra)
    assert again.returncode == 0, again.stderr
    assert "resuming" in again.stdout + again.stderr
    a_sel = json.loads(whole.stdout.strip().splitlines()[-1])["tokenizer_selection"]
    b_sel = json.loads(again.stdout.strip().splitlines()[-1])["tokenizer_selection"]
    assert [c["chosen"] for c in a_sel] == [c["chosen"] for c in b_sel]
    for x, y in zip(a_sel, b_sel, strict=True):
        assert y["lost_contact_mm"] == pytest.approx(x["lost_contact_mm"], abs=1e-2)
    a = torch.load(tmp_path / "whole" / "policy.pt", weights_only=True)["state_dict"]
    b = torch.load(run / "policy.pt", weights_only=True)["state_dict"]
    for key in a:
        if a[key].dtype.is_floating_point:
            torch.testing.assert_close(b[key], a[key], rtol=1e-5, atol=1e-6, msg=key)
