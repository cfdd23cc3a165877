"""`tactar bench feedback`: which way a trained fast policy moves the arm when contact is lost,
measured offline on the real demonstrations the tiny session policy was trained on."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import tactar_command

pytest.importorskip("torch")


def test_the_bench_measures_the_decoders_answer_to_a_lost_contact(
        tmp_path: Path, trained, wipe_zarr: Path) -> None:
    plot = tmp_path / "feedback.png"
    proc = subprocess.run([*tactar_command(), "bench", "feedback", "--policy",
                           str(trained.checkpoint.parent), "--data", str(wipe_zarr),
                           "--plot", str(plot), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["windows"] > 20  # the sponge is pressed for ~2 s of each 6 s demonstration
    along = np.asarray(result["along_mm"])
    assert along.shape == (len(result["scales"]), len(result["steps"])) == (3, 3)
    assert np.isfinite(along).all()
    lost = along[result["scales"].index(0.0)]
    # a decoder that reads the force answers a lost contact by moving the target, mm not um
    assert np.abs(lost).max() > 0.5, along
    assert result["figures"][0]["value"] == pytest.approx(lost[-1], abs=1e-3)
    verdict = "retracts" if lost[-1] > 1 else "presses on" if lost[-1] < -1 else "ignores"
    assert verdict in proc.stdout
    assert plot.stat().st_size > 10_000


def test_a_decoder_deaf_to_its_feedback_does_not_move(tmp_path: Path, trained,
                                                      wipe_zarr: Path) -> None:
    import torch

    from tactar.policy import feedback_response, load_checkpoint, save_checkpoint

    model, meta = load_checkpoint(trained.checkpoint)
    with torch.no_grad():  # the GRU's input weights on the feedback columns (after the latent)
        model.tokenizer.gru.weight_ih_l0[:, -meta.feedback_dim:] = 0.0
    deaf = save_checkpoint(tmp_path / "deaf" / "policy.pt", model, meta)
    r = feedback_response(deaf, wipe_zarr)
    assert r.windows > 20
    np.testing.assert_allclose(r.along_mm, 0.0, atol=1e-3)
    heard = feedback_response(trained.checkpoint, wipe_zarr)
    assert np.abs(heard.along_mm).max() > 0.5


def test_no_window_in_contact_is_one_clear_error(trained, wipe_zarr: Path) -> None:
    proc = subprocess.run([*tactar_command(), "bench", "feedback", "--policy",
                           str(trained.checkpoint.parent), "--data", str(wipe_zarr),
                           "--contact", "500"], capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no window stays above 500 N" in lines[0], proc.stderr


@pytest.mark.parametrize("case", ["absolute", "anchored", "no wrench", "steps"])
def test_what_the_probe_cannot_measure_is_one_clear_error(tmp_path: Path, trained,
                                                          wipe_zarr: Path, case: str) -> None:
    """Each refusal names what is wrong before any window is decoded: a probe that went on
    would report millimetres in a frame they are not in."""
    import dataclasses
    import shutil

    from tactar.errors import InputError
    from tactar.policy import feedback_response, load_checkpoint, save_checkpoint

    checkpoint, dataset, steps = trained.checkpoint, wipe_zarr, None
    if case in ("absolute", "anchored"):  # the same weights, actions declared another way
        model, meta = load_checkpoint(trained.checkpoint)
        change = {"relative": False} if case == "absolute" else {"anchor": "vase"}
        meta.window = dataclasses.replace(meta.window, **change)
        checkpoint = save_checkpoint(tmp_path / case / "policy.pt", model, meta)
    elif case == "no wrench":  # a real export without its force stream
        dataset = tmp_path / "no-wrench.zarr"
        shutil.copytree(wipe_zarr, dataset)
        shutil.rmtree(dataset / "data" / "main_robot_tcp_wrench")
    else:
        steps = (4, 16)  # the tiny policy's chunk has 16 actions: 0..15
    expected = {"absolute": "relative to the TCP", "anchored": "anchored at an object",
                "no wrench": "no main_robot_tcp_wrench", "steps": "within the chunk's 16"}
    with pytest.raises(InputError, match=expected[case]):
        feedback_response(checkpoint, dataset, steps=steps)
