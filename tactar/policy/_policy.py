"""The Reactive Diffusion Policy: its configuration, its networks, its checkpoint file and
its run-time use (slow plan at ~1 Hz, fast action at the feedback rate).

A checkpoint is one ``torch.save`` file of tensors and a JSON string (no pickled objects:
it loads with ``torch.load(..., weights_only=True)``). It carries everything needed to act
on live data: the feature keys, the normalisers, the latent scale and each tactile
sensor's PCA, so the embedding of live marker flow is exactly the one trained on.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from tactar.errors import InputError
from tactar.policy._data import (
    FeatureSpec,
    Normalizer,
    WindowSpec,
    action_base,
    action_to_targets,
    episode_proprio,
    resize_image,
)
from tactar.policy._diffusion import DiffusionConfig, LatentDiffusion
from tactar.policy._tokenizer import AsymmetricTokenizer, TokenizerConfig
from tactar.policy._vision import ImageEncoder
from tactar.schema import pose9_of, transform_of
from tactar.tactile.pca import TactilePCA

CHECKPOINT_FORMAT = "tactar-rdp/1"


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of the networks (defaults: the paper's tokenizer; a CPU-sized U-Net).

    Attributes:
        hidden_dim / latent_dim / downsample / kl_weight: the asymmetric tokenizer.
        down_dims / kernel_size: the slow policy's 1D U-Net (the paper: 512, 1024, 2048 on a GPU).
        train_diffusion_steps / inference_diffusion_steps: DDPM / DDIM steps (paper 100 / 8).
        image_hw: camera images are resized to this (H, W) for the image encoder.
        image_feature_dim: features per camera image.
        policy: "rdp" (the slow policy samples a latent chunk, the fast tokenizer decodes it
            step by step with the feedback) or "dp" (Diffusion Policy, the paper's baseline:
            the diffusion samples the action chunk itself, executed open loop).
        tokenizer: "asymmetric" (the decoder reads the feedback: RDP) or "symmetric" (the
            paper's ablation: a plain VAE tokenizer, no feedback).
    """

    hidden_dim: int = 32
    latent_dim: int = 8
    downsample: int = 4
    kl_weight: float = 1e-6
    down_dims: tuple[int, ...] = (64, 128)
    kernel_size: int = 3
    train_diffusion_steps: int = 100
    inference_diffusion_steps: int = 8
    image_hw: tuple[int, int] = (96, 128)
    image_feature_dim: int = 64
    policy: str = "rdp"
    tokenizer: str = "asymmetric"

    def __post_init__(self) -> None:
        if self.policy not in ("rdp", "dp"):
            raise InputError(f"unknown policy {self.policy!r}; use rdp or dp")
        if self.tokenizer not in ("asymmetric", "symmetric"):
            raise InputError(f"unknown tokenizer {self.tokenizer!r}; use asymmetric or symmetric")

    @property
    def uses_feedback(self) -> bool:
        """The fast policy reads the feedback at every step (RDP's asymmetric tokenizer)."""
        return self.policy == "rdp" and self.tokenizer == "asymmetric"


class RDPModel(nn.Module):
    """Tokenizer (fast), latent diffusion (slow) and the slow policy's observation encoder."""

    def __init__(self, features: FeatureSpec, window: WindowSpec, model: ModelConfig,
                 proprio_dim: int, feedback_dim: int) -> None:
        super().__init__()
        self.tokenizer: AsymmetricTokenizer | None = None
        latent_steps, latent_dim = window.horizon, features.action_dim  # DP: actions themselves
        if model.policy == "rdp":
            self.tokenizer = AsymmetricTokenizer(TokenizerConfig(
                action_dim=features.action_dim,
                feedback_dim=feedback_dim if model.uses_feedback else 0,
                horizon=window.horizon, downsample=model.downsample, hidden_dim=model.hidden_dim,
                latent_dim=model.latent_dim, kl_weight=model.kl_weight))
            latent_steps, latent_dim = window.horizon // model.downsample, model.latent_dim
        self.cameras = nn.ModuleDict({
            _module_name(c): ImageEncoder(model.image_feature_dim) for c in features.cameras
        })
        self.camera_keys = features.cameras
        per_step = proprio_dim + model.image_feature_dim * len(features.cameras)
        cond_dim = window.obs_steps * per_step
        self.diffusion = LatentDiffusion(DiffusionConfig(
            latent_steps=latent_steps, latent_dim=latent_dim,
            cond_dim=cond_dim, down_dims=tuple(model.down_dims), kernel_size=model.kernel_size,
            train_steps=model.train_diffusion_steps,
            inference_steps=model.inference_diffusion_steps))

    def condition(self, proprio: Tensor, images: dict[str, Tensor]) -> Tensor:
        """(B, To, P) normalised proprio + {camera: (B, To, H, W, 3) uint8} -> (B, C)."""
        b, to = proprio.shape[:2]
        parts = [proprio.reshape(b, -1)]
        for key in self.camera_keys:
            img = images[key].reshape(b * to, *images[key].shape[2:])
            x = img.permute(0, 3, 1, 2).float() / 255.0
            parts.append(self.cameras[_module_name(key)](x).reshape(b, -1))
        return torch.cat(parts, dim=-1)


def _module_name(key: str) -> str:
    return key.replace(".", "_")


@dataclass
class PolicyMeta:
    """What a checkpoint says besides the weights (the JSON half of the file)."""

    features: FeatureSpec
    window: WindowSpec
    model: ModelConfig
    proprio_norm: Normalizer
    action_norm: Normalizer
    feedback_norm: Normalizer
    latent_mean: NDArray[np.float32]
    latent_std: NDArray[np.float32]
    pcas: dict[str, dict[str, Any]] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)

    @property
    def proprio_dim(self) -> int:
        return int(self.proprio_norm.scale.shape[0])

    @property
    def feedback_dim(self) -> int:
        return int(self.feedback_norm.scale.shape[0])

    def tactile_pca(self, sensor: str) -> TactilePCA:
        """The checkpoint's PCA of ``sensor`` (the export's), so that its embedding is computed
        by the project's one embedding code."""
        p = self.pcas[sensor]
        return TactilePCA(sensor=p["profile"], mean=np.asarray(p["mean"], np.float64),
                          components=np.asarray(p["components"], np.float64),
                          explained_variance=np.zeros(len(p["components"])),
                          reconstruction_rmse_px=np.zeros(0))

    def to_json(self) -> str:
        return json.dumps({
            "features": self.features.to_dict(),
            "window": asdict(self.window),
            "model": asdict(self.model),
            "proprio_norm": self.proprio_norm.to_dict(),
            "action_norm": self.action_norm.to_dict(),
            "feedback_norm": self.feedback_norm.to_dict(),
            "latent_mean": self.latent_mean.tolist(),
            "latent_std": self.latent_std.tolist(),
            "pcas": {s: {"profile": p["profile"], "mean": np.asarray(p["mean"]).tolist(),
                         "components": np.asarray(p["components"]).tolist()}
                     for s, p in self.pcas.items()},
            "training": self.training,
        })

    @classmethod
    def from_json(cls, text: str) -> PolicyMeta:
        d = json.loads(text)
        model = d["model"]
        model["down_dims"] = tuple(model["down_dims"])
        model["image_hw"] = tuple(model["image_hw"])
        return cls(
            features=FeatureSpec.from_dict(d["features"]),
            window=WindowSpec(**{"objects_in_tcp": False, **d["window"]}),
            model=ModelConfig(**model),
            proprio_norm=Normalizer.from_dict(d["proprio_norm"]),
            action_norm=Normalizer.from_dict(d["action_norm"]),
            feedback_norm=Normalizer.from_dict(d["feedback_norm"]),
            latent_mean=np.asarray(d["latent_mean"], np.float32),
            latent_std=np.asarray(d["latent_std"], np.float32),
            pcas={s: {"profile": p["profile"], "mean": np.asarray(p["mean"]),
                      "components": np.asarray(p["components"])} for s, p in d["pcas"].items()},
            training=d.get("training", {}),
        )


def build_model(meta: PolicyMeta) -> RDPModel:
    return RDPModel(meta.features, meta.window, meta.model, meta.proprio_dim, meta.feedback_dim)


def save_checkpoint(path: str | Path, model: RDPModel, meta: PolicyMeta) -> Path:
    """Write atomically (a killed trainer never leaves a half checkpoint)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".partial")
    torch.save({"format": CHECKPOINT_FORMAT, "meta": meta.to_json(),
                "state_dict": model.state_dict()}, tmp)
    tmp.replace(p)
    return p


def load_checkpoint(path: str | Path, device: str = "cpu") -> tuple[RDPModel, PolicyMeta]:
    p = Path(path)
    if p.is_dir():
        p = p / "policy.pt"
    if not p.is_file():
        raise InputError(f"{p}: no such checkpoint (train one with `tactar train DATA.zarr`)")
    try:
        blob = torch.load(p, map_location=device, weights_only=True)
    except Exception as exc:
        raise InputError(f"{p}: not a tactar policy checkpoint ({exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        fmt = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise InputError(f"{p}: format {fmt!r}, expected {CHECKPOINT_FORMAT!r}")
    meta = PolicyMeta.from_json(blob["meta"])
    model = build_model(meta).to(device)
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model, meta


# ------------------------------------------------------------------ run time


@dataclass
class Observation:
    """One step's raw observation, keyed like the dataset (``<arm>_robot_tcp_pose`` ...).

    ``values`` holds the low-dim keys the policy reads (including the feedback keys) and
    ``images`` the camera keys (RGB uint8 at any size).
    """

    values: dict[str, NDArray[Any]]
    images: dict[str, NDArray[np.uint8]] = field(default_factory=dict)


class RDPPolicy:
    """Acts with a trained checkpoint: ``plan`` at the slow rate, ``act`` at the fast rate.

    Feed every step's observation with :meth:`observe`; call :meth:`plan` when a new chunk
    is due (it reads the history), then :meth:`act` once per step with the newest feedback.
    Poses in and out are in the robot world frame.
    """

    def __init__(self, model: RDPModel, meta: PolicyMeta, *, device: str = "cpu",
                 seed: int = 0) -> None:
        self.model, self.meta, self.device = model, meta, device
        self.generator = torch.Generator(device=device).manual_seed(seed)
        w = meta.window
        self._history: list[Observation] = []
        self._keep = (w.obs_steps - 1) * w.obs_stride + 1
        self._state: Any = None
        self._base: dict[str, NDArray[np.float32]] = {}
        self._fade: _Fade | None = None
        self._rebase: _Rebase | None = None
        self._last: dict[str, NDArray[np.float32]] = {}
        self.plans = 0

    @classmethod
    def load(cls, path: str | Path, *, device: str = "cpu", seed: int = 0) -> RDPPolicy:
        model, meta = load_checkpoint(path, device)
        return cls(model, meta, device=device, seed=seed)

    @property
    def features(self) -> FeatureSpec:
        return self.meta.features

    @property
    def horizon(self) -> int:
        return self.meta.window.horizon

    def reset(self) -> None:
        self._history.clear()
        self._state = None
        self._base = {}
        self._fade = None
        self._rebase = None
        self._last = {}

    def observe(self, obs: Observation) -> None:
        missing = [k for k in (*self.features.proprio, *self.features.feedback)
                   if k not in obs.values]
        missing += [k for k in self.features.cameras if k not in obs.images]
        if missing:
            raise InputError(f"observation lacks {', '.join(missing)}")
        self._history.append(obs)
        del self._history[: -self._keep]

    def window(self) -> list[Observation]:
        """The observations the next plan conditions on (a snapshot: the list is new)."""
        w = self.meta.window
        n = len(self._history)
        idx = [max(0, n - 1 - w.obs_stride * k) for k in range(w.obs_steps - 1, -1, -1)]
        return [self._history[i] for i in idx]

    def sample(self, window: list[Observation] | None = None) -> Plan:
        """Sample a chunk from ``window`` (default: the current one) without installing it:
        the slow policy, safe to run on another thread than :meth:`act`."""
        window = window if window is not None else self.window()
        return self.plan_from(self.sample_latent(window), window)

    @torch.no_grad()
    def sample_latent(self, window: list[Observation]) -> NDArray[np.float32]:
        """The slow policy alone: ``window`` -> (1, t, d) latent chunk (the tokenizer's
        scale), or the (1, T, A) normalised action chunk for Diffusion Policy. Plain numbers,
        so another process can sample them (``tactar.policy.PlannerProcess``)."""
        if not window:
            raise RuntimeError("observe() at least one step before plan()")
        # the window as a one-window "episode", cut exactly as in training
        ep = {k: np.stack([np.asarray(o.values[k], np.float32).reshape(-1) for o in window])
              for k in self.features.proprio}
        proprio = self.meta.proprio_norm(episode_proprio(
            ep, self.features, np.arange(len(window))[None],
            relative=bool(self.meta.window.relative_obs),
            objects_in_tcp=self.meta.window.objects_in_tcp, anchor=self.meta.window.anchor,
            anchor_within=self.meta.window.anchor_within))
        images = {k: torch.from_numpy(np.stack([resize_image(o.images[k], self.meta.model.image_hw)
                                                for o in window])[None]).to(self.device)
                  for k in self.features.cameras}
        cond = self.model.condition(torch.from_numpy(proprio).to(self.device), images)
        z = self.model.diffusion.sample(cond, generator=self.generator)
        z = z * torch.from_numpy(self.meta.latent_std).to(z) + torch.from_numpy(
            self.meta.latent_mean).to(z)
        return np.ascontiguousarray(z.cpu().numpy(), np.float32)

    @torch.no_grad()
    def plan_from(self, latent: NDArray[np.float32], window: list[Observation]) -> Plan:
        """The plan of a sampled ``latent`` (:meth:`sample_latent`), anchored at the TCP
        poses (or the anchor object's pose) of the window's newest observation."""
        if not window:
            raise RuntimeError("observe() at least one step before plan()")
        z = torch.from_numpy(np.asarray(latent, np.float32)).to(self.device)
        tokenizer = self.model.tokenizer
        state = _Chunk(z, 0) if tokenizer is None else tokenizer.start(z)
        latest = window[-1]
        base = action_base(latest.values, self.features, self.meta.window.anchor,
                           within=self.meta.window.anchor_within)
        return Plan(state=state, base=base, observation=latest)

    @torch.no_grad()
    def install(self, plan: Plan, *, skip: int = 0, crossfade: int = 0,
                rebase: int = 0) -> None:
        """Execute ``plan`` from now on, its first ``skip`` actions dropped (latency
        matching: they are in the past when it arrives).

        ``crossfade``: over this many steps the actions go over linearly from the rest of
        the chunk being executed to the new one (at most what is left of the old chunk).
        Two chunks sampled a second apart need not agree where they overlap; without it
        the target jumps by their difference at the switch, a jolt when the tool presses
        on something.

        ``rebase``: the new chunk starts at the position last commanded: the difference
        between that and the chunk's first target (after the skipped ones) is added to its
        targets' positions, fading linearly to nothing over this many steps, so the chunk
        ends where it was sampled to. A chunk anchored at an object must read where the arm
        is from the observation and misses it by millimetres (each one a jolt); one
        anchored at the TCP starts there by construction.
        """
        fade = None
        if crossfade > 0 and self._state is not None and self.steps_left > 0:
            fade = _Fade(self._state, self._base, min(crossfade, self.steps_left))
        last = self._last
        self._state, self._base, self._fade, self._rebase = plan.state, plan.base, None, None
        self.plans += 1
        self.skip(skip)
        self._fade = fade
        if rebase > 0 and last:
            fb_t = (self._feedback(self._history[-1] if self._history else plan.observation)
                    if self.model.tokenizer is not None else None)
            first, _ = self._decode(self._state, self._base, fb_t)  # the state is not consumed
            self._rebase = _Rebase({arm: (last[arm] - first[arm][0][:3]).astype(np.float32)
                                    for arm in first if arm in last}, rebase)

    def continue_from(self, positions: dict[str, NDArray[np.floating]] | None) -> None:
        """Where each arm was last commanded to (world, m): the start of the next rebased
        chunk (``install(rebase=...)``). The policy remembers its own last targets; after
        someone else moved or held the arm (an operator's takeover, a stop) those are
        stale and a rebased chunk would start by jumping back to them. ``None``: forget,
        the next chunk starts as sampled."""
        self._last = ({} if positions is None else
                      {arm: np.asarray(p, np.float32).reshape(-1)[:3].copy()
                       for arm, p in positions.items()})

    def plan(self, *, crossfade: int = 0, skip: int = 0, rebase: int = 0) -> None:
        """Sample a latent chunk from the observation history (the slow policy) and
        install it (:meth:`install`)."""
        self.install(self.sample(), skip=skip, crossfade=crossfade, rebase=rebase)

    @torch.no_grad()
    def preview(self, plan: Plan) -> dict[str, NDArray[np.float32]]:
        """Where ``plan`` takes each arm's TCP: (T, 3) world positions of its actions,
        decoded with the feedback of its observation held constant (the fast policy then
        corrects them with the feedback as it comes)."""
        tokenizer = self.model.tokenizer
        fb_t = self._feedback(plan.observation) if tokenizer is not None else None
        state = plan.state
        out: dict[str, list[NDArray[np.float32]]] = {a: [] for a in self.features.arms}
        for step in range(self.horizon):
            if tokenizer is None:
                action = state.actions[:, step]
            else:
                action, state = tokenizer.step(state, fb_t)
            a = self.meta.action_norm.inverse(action[0].cpu().numpy())
            for arm, (pose, _) in action_to_targets(
                    a, plan.base, self.features, relative=self.meta.window.relative).items():
                out[arm].append(pose[:3])
        return {arm: np.asarray(v, np.float32) for arm, v in out.items()}

    def as_installed(self, preview: dict[str, NDArray[np.float32]], skipped: int,
                     ) -> dict[str, NDArray[np.float32]]:
        """``preview`` (:meth:`preview` of the plan just installed with ``skip=skipped``) as
        it will be executed: shifted by the rebase offset that fades out from its first
        executed action, so that what the page shows starts at the arm, as the arm does."""
        rebase = self._rebase
        if rebase is None:
            return preview
        out = dict(preview)
        for arm, offset in rebase.offset.items():
            if arm not in preview:
                continue
            share = rebase.share(np.arange(len(preview[arm])) - skipped - rebase.done)
            out[arm] = preview[arm] + share[:, None].astype(np.float32) * offset
        return out

    @property
    def steps_left(self) -> int:
        """Actions left in the current chunk (0 before the first plan)."""
        return 0 if self._state is None else self.horizon - self._state.step

    @torch.no_grad()
    def act(self, obs: Observation | None = None) -> dict[str, tuple[NDArray[np.float32], float]]:
        """The next action of the chunk, corrected by the newest feedback (the fast policy).

        ``obs`` (default: the last observed) supplies the feedback keys. Returns
        ``{arm: (pose9 in world, gripper width m)}``.
        """
        if self._state is None or self.steps_left <= 0:
            raise RuntimeError("no plan left: call plan() first")
        fb_t = None
        if self.model.tokenizer is not None:
            fb_t = self._feedback(obs if obs is not None else self._history[-1])
        targets, self._state = self._decode(self._state, self._base, fb_t)
        fade = self._fade
        if fade is not None:
            old, fade.state = self._decode(fade.state, fade.base, fb_t)
            fade.done += 1
            w = fade.done / (fade.steps + 1)  # the new chunk's share, 1/(n+1) .. n/(n+1)
            if fade.done >= fade.steps:
                self._fade = None
            targets = {arm: (_blend_pose9(old[arm][0], pose, w),
                             (1.0 - w) * old[arm][1] + w * width)
                       for arm, (pose, width) in targets.items()}
        rebase = self._rebase
        if rebase is not None:
            share = float(rebase.share(rebase.done))  # 1 at the chunk's first action
            rebase.done += 1
            if rebase.done >= rebase.steps:
                self._rebase = None
            targets = {arm: (_shifted(pose, share * rebase.offset[arm])
                             if arm in rebase.offset else pose, width)
                       for arm, (pose, width) in targets.items()}
        self._last = {arm: np.array(pose[:3], np.float32) for arm, (pose, _) in targets.items()}
        return targets

    def _decode(self, state: Any, base: dict[str, NDArray[np.float32]], fb_t: Tensor | None,
                ) -> tuple[dict[str, tuple[NDArray[np.float32], float]], Any]:
        """The next action of one chunk's decoder ``state`` as world targets, and the
        state after it."""
        tokenizer = self.model.tokenizer
        if tokenizer is None:  # Diffusion Policy: the sampled chunk, open loop
            action = state.actions[:, state.step]
            state = _Chunk(state.actions, state.step + 1)
        else:
            action, state = tokenizer.step(state, fb_t)
        a = self.meta.action_norm.inverse(action[0].cpu().numpy())
        if not np.all(np.isfinite(a)):
            raise FloatingPointError("the policy produced a non-finite action")
        return action_to_targets(a, base, self.features, relative=self.meta.window.relative), state

    def _feedback(self, obs: Observation) -> Tensor | None:
        """The fast policy's (1, F) normalised feedback row from ``obs`` (None without)."""
        if not self.meta.model.uses_feedback:
            return None
        fb = np.concatenate([np.asarray(obs.values[k], np.float32).reshape(-1)
                             for k in self.features.feedback])
        return torch.from_numpy(self.meta.feedback_norm(fb))[None].to(self.device)

    def skip(self, steps: int) -> None:
        """Latency matching: drop the first ``steps`` actions of the chunk, fed the latest
        feedback (they are already in the past when the plan arrives)."""
        # the skipped actions are the new chunk's alone, and never commanded
        fade, rebase, last = self._fade, self._rebase, self._last
        self._fade = self._rebase = None
        for _ in range(min(steps, max(0, self.steps_left - 1))):
            self.act()
        self._fade, self._rebase, self._last = fade, rebase, last


@dataclass(frozen=True)
class Plan:
    """A sampled chunk not yet executed: the decoder state, the TCP poses its relative
    actions are anchored to, and the observation it was sampled from."""

    state: Any
    base: dict[str, NDArray[np.float32]]
    observation: Observation


@dataclass(frozen=True)
class _Chunk:
    """A Diffusion Policy chunk being executed: (1, T, A) normalised actions, next index."""

    actions: Tensor
    step: int


@dataclass
class _Fade:
    """The rest of the previous chunk while a new one fades in: its decoder state, the
    TCP poses it is anchored to, the crossfade's length and the steps of it done."""

    state: Any
    base: dict[str, NDArray[np.float32]]
    steps: int
    done: int = 0


@dataclass
class _Rebase:
    """A new chunk's offset (per arm, m) to the position last commanded, fading out over
    ``steps`` actions (:meth:`RDPPolicy.install`)."""

    offset: dict[str, NDArray[np.float32]]
    steps: int
    done: int = 0

    def share(self, k: Any) -> Any:
        """The part of the offset still added at the chunk's ``k``-th executed action (0:
        its first; all of it before, none from ``steps`` on); ``k`` may be an array."""
        return np.clip(1.0 - np.asarray(k, np.float64) / self.steps, 0.0, 1.0)


def _shifted(pose: NDArray[np.float32], dp: NDArray[np.float32]) -> NDArray[np.float32]:
    out = np.array(pose, np.float32)
    out[:3] += dp
    return out


def _blend_pose9(a: NDArray[np.float32], b: NDArray[np.float32], w: float) -> NDArray[np.float32]:
    """``(1 - w) a + w b`` of two pose9s, its rotation re-orthonormalised."""
    mixed = (1.0 - w) * np.asarray(a, np.float64) + w * np.asarray(b, np.float64)
    return pose9_of(transform_of(mixed)).astype(np.float32)
