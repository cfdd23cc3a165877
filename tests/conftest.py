"""Shared fixtures. Tests use real parts: real OpenCV, real files, real processes."""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

os.environ.setdefault("MUJOCO_GL", "egl")


def _machine_slowness() -> float:
    """How many times slower than the machine the waits were sized on (cv2.cvtColor
    320x240 in 25 us) this one is, at least 1 and at most 6."""
    from tactar.bench._util import machine_reference_us

    return min(6.0, max(1.0, machine_reference_us() / 25.0))


SLOWNESS = _machine_slowness()


def patience(seconds: float) -> float:
    """A bound on a wait (never a timing assertion), stretched on a slower machine: on one
    3x slower than the reference, a planner's start, a page's load or a settling arm take
    3x as long and must not fail a test that checks what happens, not how fast."""
    return seconds * SLOWNESS


def pytest_report_header() -> str:
    return f"tactar: waits and timeouts stretched x{SLOWNESS:.2f} for this machine's speed"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    base = float(config.getini("timeout") or 300)
    for item in items:
        marker = item.get_closest_marker("timeout")
        seconds = float(marker.args[0]) if marker is not None and marker.args else base
        item.add_marker(pytest.mark.timeout(patience(seconds)))


@pytest.fixture(autouse=True)
def _isolated_config(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """Never read or write the developer's real config directory."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path_factory.mktemp("xdg-config")))


@pytest.fixture(autouse=True)
def _earlier_tests_heap_frozen() -> Iterator[None]:
    """Keep the objects of the tests before this one out of the garbage collector's sight
    while it runs, as ``tactar serve`` does with its start-up heap: a full collection over
    hundreds of tests' objects stops every thread for most of a second on a slow machine,
    which an in-process server's 200 ms deadman rightly counts as silence."""
    gc.freeze()
    yield
    gc.unfreeze()


def tactar_command() -> list[str]:
    return [sys.executable, "-m", "tactar"]


def kill_when(proc: subprocess.Popen[bytes], ready: Callable[[], bool],
              timeout_s: float = 120.0) -> None:
    """SIGKILL ``proc`` as soon as ``ready()`` holds (or it ends, or ``timeout_s`` passes):
    an interruption at a chosen point of a run, the way a crash or a power cut makes one."""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline and proc.poll() is None and not ready():
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)


def saved_run_state(run: Path) -> dict:
    """What a training's resume file says (stage, epoch, rollout checks); {} before it has
    one. The file is replaced atomically, so a read never sees half of it."""
    import json

    import torch

    try:
        blob = torch.load(run / "resume.pt", weights_only=True)
    except (FileNotFoundError, RuntimeError, EOFError):
        return {}
    return {"stage": blob["stage"], "epoch": int(blob["epoch"]),
            "checks": json.loads(blob.get("checks", "[]"))}


# --------------------------------------------------- a real (tiny) trained policy, built once


@pytest.fixture(scope="session")
def wipe_zarr(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three 6 s scripted wipe demonstrations (tactile flow, no images), exported."""
    from tactar.export import ExportConfig, export_zarr
    from tactar.record._sim import SimRecordConfig, record_sim_episodes

    root = tmp_path_factory.mktemp("policy-data")
    record_sim_episodes(SimRecordConfig(task="wipe", episodes=3, out_dir=root / "rec",
                                        seconds=6.0, cameras=False, tactile_images=False))
    out = root / "wipe.zarr"
    export_zarr(root / "rec", out, ExportConfig(progress=False))
    return out


@pytest.fixture(scope="session")
def trained(wipe_zarr: Path, tmp_path_factory: pytest.TempPathFactory):
    """A tiny policy trained for a few epochs (enough for losses to fall): a TrainResult."""
    from tactar.policy import ModelConfig, TrainConfig, WindowSpec, train_rdp

    tiny = ModelConfig(hidden_dim=32, latent_dim=4, down_dims=(32, 64), image_feature_dim=16,
                       image_hw=(48, 64))
    out = tmp_path_factory.mktemp("policy-run")
    return train_rdp(TrainConfig(dataset=wipe_zarr, out_dir=out, model=tiny,
                                 window=WindowSpec(horizon=16), tokenizer_epochs=25,
                                 diffusion_epochs=25, batch_size=64, progress=False,
                                 objects=False))


def pressing_down(checkpoint: Path, R_world_tcp: np.ndarray, depth_m: float = 0.04):
    """``checkpoint``'s model with a fast policy that asks for the same action whatever the
    plan: ``depth_m`` straight down (world -z) from the TCP the chunk starts at (its rotation
    ``R_world_tcp``), unrotated, so that every plan moves the arm down until it presses on
    what is below."""
    import torch

    from tactar.policy import load_checkpoint
    from tactar.schema import pose9_from_parts

    model, meta = load_checkpoint(checkpoint)
    step = pose9_from_parts(R_world_tcp.T @ np.array([0.0, 0.0, -depth_m]), np.eye(3))
    action = meta.action_norm(np.concatenate([step, [0.0]]))  # pose9 + gripper width
    with torch.no_grad():
        model.tokenizer.head.weight.zero_()
        model.tokenizer.head.bias.copy_(torch.as_tensor(action))
    return model, meta
