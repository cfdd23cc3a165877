"""Fixtures of the policy tests: real simulated demonstrations, a real export, a real
(tiny) training run. Built once per session: they are the slow part."""

from __future__ import annotations

from pathlib import Path

import pytest

from tactar.export import ExportConfig, export_zarr
from tactar.policy import ModelConfig, TrainConfig, TrainResult, WindowSpec, train_rdp
from tactar.record._sim import SimRecordConfig, record_sim_episodes

TINY_MODEL = ModelConfig(hidden_dim=32, latent_dim=4, down_dims=(32, 64), image_feature_dim=16,
                         image_hw=(48, 64))


@pytest.fixture(scope="session")
def wipe_zarr(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three 6 s scripted wipe demonstrations (tactile flow, no images), exported."""
    root = tmp_path_factory.mktemp("policy-data")
    record_sim_episodes(SimRecordConfig(task="wipe", episodes=3, out_dir=root / "rec",
                                        seconds=6.0, cameras=False, tactile_images=False))
    out = root / "wipe.zarr"
    export_zarr(root / "rec", out, ExportConfig(progress=False))
    return out


@pytest.fixture(scope="session")
def trained(wipe_zarr: Path, tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    """A tiny policy trained for a few epochs (enough for losses to fall)."""
    out = tmp_path_factory.mktemp("policy-run")
    return train_rdp(TrainConfig(dataset=wipe_zarr, out_dir=out, model=TINY_MODEL,
                                 window=WindowSpec(horizon=16), tokenizer_epochs=25,
                                 diffusion_epochs=25, batch_size=64, progress=False,
                                 objects=False))
