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

from tactar.policy._data import FeatureSpec, Normalizer, WindowSpec
from tactar.policy._policy import ModelConfig, Observation, PolicyMeta, RDPPolicy, build_model


def _meta(cameras: bool, model: ModelConfig) -> PolicyMeta:
    sensors = ("main_gelsight_mini", "main_mctac_5x5")
    emb = tuple(f"{s}_marker_offset_emb" for s in sensors)
    features = FeatureSpec(
        arms=("main",),
        proprio=("main_robot_tcp_pose", "main_robot_gripper_width", "main_robot_tcp_wrench", *emb),
        feedback=emb, cameras=("main_wrist_img",) if cameras else (), sensors=sensors,
        rate_hz=24.0)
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
    values: dict[str, Any] = {"main_robot_tcp_pose": pose, "main_robot_gripper_width": [0.04],
                              "main_robot_tcp_wrench": rng.normal(size=6)}
    for key in meta.features.feedback:
        values[key] = rng.normal(size=15)
    images = {k: rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
              for k in meta.features.cameras}
    return Observation(values, images)


def _percentiles(ms: list[float]) -> dict[str, float]:
    return {"p50": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}


def run_policy_benchmark(*, plans: int = 30, acts: int = 300, train_steps: int = 20,
                         device: str = "cpu") -> dict[str, Any]:
    """Figures per configuration (without / with a wrist camera)."""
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
    return results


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
        opt = torch.optim.AdamW(params, lr=1e-4)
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
