"""The journey the project exists for, the way a user goes (issue 11): demonstrations
teleoperated through a real `tactar serve` (the scripted operator on its WebSocket), mixed
with `record --sim` demonstrations, exported into one dataset, a policy trained on it and
run with `tactar eval`. Every step is the real command on what the previous one wrote."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import zarr

from tactar.record import load_episode
from tests.conftest import tactar_command

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    p = subprocess.run([*tactar_command(), *args], cwd=cwd, capture_output=True, text=True,
                       timeout=500)
    assert p.returncode == 0, p.stdout + p.stderr
    return p


def test_teleoperated_and_scripted_demos_export_train_and_run(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    p = _run("record", "--sim", "--task", "peel", "--scripted", "--through-server",
             "--episodes", "2", "--no-cameras", "--out", str(rec), "--json", cwd=tmp_path)
    teleop = json.loads(p.stdout.strip().splitlines()[-1])
    assert len(teleop) == 2 and all(e["source"] == "teleop" for e in teleop)
    assert min(e["score"] for e in teleop) >= 0.8  # the operator did the task
    for e in teleop:  # a teleoperation episode in every respect
        ep = load_episode(e["path"], images=False)
        assert set(ep.commands["main"].source) == {"teleop"}
        assert "right" in ep.controllers and ep.label == "success"
    _run("record", "--sim", "--task", "peel", "--scripted", "--episodes", "1", "--seed", "7",
         "--no-cameras", "--no-tactile-images", "--out", str(rec), cwd=tmp_path)
    data = tmp_path / "peel.zarr"
    _run("export", str(rec), "--to", "zarr", "--out", str(data), cwd=tmp_path)
    root = zarr.open_group(str(data), mode="r")
    assert len(root["meta/episode_ends"][:]) == 3  # one dataset of both kinds
    assert "main_gelsight_mini_marker_offset_emb" in root["data"]
    run = tmp_path / "run"
    _run("train", str(data), "--out", str(run), "--tokenizer-epochs", "2",
         "--diffusion-epochs", "2", "--batch-size", "16", cwd=tmp_path)
    assert (run / "policy.pt").is_file() and (run / "training.json").is_file()
    p = _run("eval", str(run), "--task", "peel", "--episodes", "1", "--seconds", "3", "--json",
             cwd=tmp_path)
    result = json.loads(p.stdout.strip().splitlines()[-1])
    assert len(result["scores"]) == 1 and 0.0 <= result["mean_score"] <= 1.0
