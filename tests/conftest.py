"""Shared fixtures. Tests use real parts: real OpenCV, real files, real processes."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _isolated_config(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """Never read or write the developer's real config directory."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path_factory.mktemp("xdg-config")))


def tactar_command() -> list[str]:
    return [sys.executable, "-m", "tactar"]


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
