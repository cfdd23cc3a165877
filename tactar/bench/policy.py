"""``tactar bench policy``: inference time of the slow and the fast policy, training speed.

Timing does not depend on the weights, so the networks are the default-sized ones,
untrained, for the simulated single-arm rig (2 tactile sensors, optionally a wrist camera).
The paper's figures (RTX 4090): slow policy 100 ms, fast policy < 1 ms.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import torch

from tactar.bench._result import BenchResult
from tactar.bench._util import Figure, machine_reference_us
from tactar.policy import (
    FeatureSpec,
    ModelConfig,
    Normalizer,
    Observation,
    PolicyMeta,
    RDPPolicy,
    WindowSpec,
    build_model,
)
from tactar.schema import Key, dataset_key, stream_name


def _meta(cameras: bool, model: ModelConfig) -> PolicyMeta:
    sensors = (stream_name("main/gelsight-mini"), stream_name("main/mctac-5x5"))
    emb = tuple(dataset_key(Key.MARKER_OFFSET_EMB, s) for s in sensors)
    features = FeatureSpec(
        arms=("main",),
        proprio=(dataset_key(Key.ROBOT_TCP_POSE, "main"),
                 dataset_key(Key.ROBOT_GRIPPER_WIDTH, "main"),
                 dataset_key(Key.ROBOT_TCP_WRENCH, "main"), *emb),
        feedback=emb, cameras=(dataset_key(Key.IMAGE, "main/wrist"),) if cameras else (),
        sensors=sensors, rate_hz=24.0)
    window = WindowSpec()

    def unit(n: int) -> Normalizer:
        return Normalizer(np.ones(n, np.float32), np.zeros(n, np.float32))

    return PolicyMeta(
        features=features, window=window, model=model, proprio_norm=unit(9 + 1 + 6 + 30),
        action_norm=unit(10), feedback_norm=unit(30),
        latent_mean=np.zeros(model.latent_dim, np.float32),
        latent_std=np.ones(model.latent_dim, np.float32),
        pcas={s: {"profile": s, "mean": np.zeros(2 * n), "components": np.zeros((15, 2 * n))}
              for s, n in zip(sensors, (63, 25), strict=True)})


def _observation(meta: PolicyMeta, rng: np.random.Generator) -> Observation:
    pose = np.array([0.5, 0.0, 0.3, 1, 0, 0, 0, -1, 0], np.float64)
    values: dict[str, Any] = {dataset_key(Key.ROBOT_TCP_POSE, "main"): pose,
                              dataset_key(Key.ROBOT_GRIPPER_WIDTH, "main"): [0.04],
                              dataset_key(Key.ROBOT_TCP_WRENCH, "main"): rng.normal(size=6)}
    for key in meta.features.feedback:
        values[key] = rng.normal(size=15)
    images = {k: rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
              for k in meta.features.cameras}
    return Observation(values, images)


def _percentiles(ms: list[float]) -> dict[str, float]:
    return {"p50": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}


def run(*, plans: int = 30, acts: int = 300, train_steps: int = 20,
        device: str = "cpu") -> BenchResult:
    """Figures per configuration (without / with a wrist camera)."""
    reference_us = machine_reference_us()  # before the load: how fast this machine is now
    rng = np.random.default_rng(0)
    results: dict[str, Any] = {"torch_threads": torch.get_num_threads(),
                               "cpu_count": os.cpu_count(), "device": device}
    model_cfg = ModelConfig()
    for name, cameras in (("tactile", False), ("tactile+camera", True)):
        meta = _meta(cameras, model_cfg)
        model = build_model(meta).to(device).eval()
        policy = RDPPolicy(model, meta, device=device)
        obs = _observation(meta, rng)
        for _ in range(meta.window.obs_steps * meta.window.obs_stride):
            policy.observe(obs)
        plan_ms, act_ms = [], []
        for i in range(plans + 3):
            t0 = time.perf_counter()
            policy.plan()
            if i >= 3:  # the first calls allocate
                plan_ms.append((time.perf_counter() - t0) * 1e3)
            for _ in range(min(policy.steps_left, max(1, acts // plans))):
                t0 = time.perf_counter()
                policy.act(obs)
                if i >= 3:
                    act_ms.append((time.perf_counter() - t0) * 1e3)
        results[name] = {"plan_ms": _percentiles(plan_ms), "act_ms": _percentiles(act_ms),
                         "train_steps_per_s": _train_speed(model, meta, train_steps, device),
                         "parameters": sum(p.numel() for p in model.parameters())}
    figures: list[Figure] = []
    notes: list[str] = []
    for name in ("tactile", "tactile+camera"):
        f = results[name]
        figures += [
            Figure(f"{name}: slow policy (plan a chunk), p50", f["plan_ms"]["p50"], 100.0, "ms"),
            Figure(f"{name}: fast policy (one action), p50", f["act_ms"]["p50"], 1.0, "ms"),
            Figure(f"{name}: fast policy (one action), p99", f["act_ms"]["p99"], 1.0, "ms"),
        ]
        speed = f["train_steps_per_s"]
        notes.append(
            f"{name}: {f['parameters']:,} parameters; training at batch 64: tokenizer "
            f"{speed['tokenizer']:.0f} steps/s, slow policy {speed['diffusion']:.1f} steps/s"
        )
    notes.append("reference: the paper on an RTX 4090: slow policy 100 ms, fast policy < 1 ms")
    return BenchResult(
        title=(
            f"policy benchmark: default-size networks, 1 arm, 2 tactile sensors; {device}, "
            f"{results['torch_threads']} torch threads on {results['cpu_count']} cores"
        ),
        figures=figures,
        notes=notes,
        data=results,
        reference_us=reference_us,
    )


def _train_speed(model: Any, meta: PolicyMeta, steps: int, device: str) -> dict[str, float]:
    """Optimiser steps per second at batch 64 for each stage."""
    b, w = 64, meta.window
    actions = torch.randn(b, w.horizon, meta.features.action_dim, device=device)
    feedback = torch.randn(b, w.horizon, meta.feedback_dim, device=device)
    proprio = torch.randn(b, w.obs_steps, meta.proprio_dim, device=device)
    images = {k: torch.randint(0, 255, (b, w.obs_steps, *meta.model.image_hw, 3),
                               dtype=torch.uint8, device=device) for k in meta.features.cameras}
    z0 = torch.randn(b, w.horizon // meta.model.downsample, meta.model.latent_dim, device=device)
    model.train()
    out = {}
    for stage in ("tokenizer", "diffusion"):
        params = list(model.tokenizer.parameters()) if stage == "tokenizer" else \
            [*model.diffusion.parameters(), *model.cameras.parameters()]
        opt = torch.optim.AdamW(params, lr=1e-4, foreach=True)  # as tactar train steps it
        t0 = 0.0
        for i in range(steps + 2):
            if i == 2:
                t0 = time.perf_counter()
            if stage == "tokenizer":
                loss = model.tokenizer.loss(actions, feedback)["loss"]
            else:
                loss = model.diffusion.loss(z0, model.condition(proprio, images))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        out[stage] = steps / (time.perf_counter() - t0)
    model.eval()
    return out
