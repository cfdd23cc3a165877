"""``tactar train``: the two training stages of RDP on a zarr export.

Stage 1 fits the asymmetric tokenizer (fast policy) on action chunks and their feedback;
stage 2 freezes it, encodes every chunk to its latent and fits the latent diffusion
policy (slow policy) on the observations. Writes ``policy.pt`` (after each stage, so a
stopped run keeps stage 1), ``training.json`` (figures) and ``training.png`` (curves).
"""

from __future__ import annotations

import copy
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from tactar.errors import ConfigError, InputError
from tactar.policy._data import (
    FeatureSpec,
    Normalizer,
    ReplayData,
    Windows,
    WindowSpec,
    action_range,
    choose_features,
    load_replay,
    raw_windows,
)
from tactar.policy._dist import Dist, init_dist
from tactar.policy._policy import (
    ModelConfig,
    PolicyMeta,
    RDPModel,
    build_model,
    load_checkpoint,
    save_checkpoint,
)
from tactar.policy._reactivity import (
    check_probeable,
    in_contact_windows,
    tokenizer_response,
    window_force,
)
from tactar.policy._selection import RolloutSelection, choose_checked, run_check
from tactar.policy._sim_eval import check_scene
from tactar.policy._tokenizer import AsymmetricTokenizer
from tactar.schema import Key, dataset_key


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Attributes:
        dataset: the zarr export (``tactar export DIR --to zarr``).
        out_dir: where ``policy.pt``, ``training.json`` and ``training.png`` go.
        feedback: fast-policy input: "tactile", "force" or "auto".
        cameras: use the dataset's camera images in the slow policy.
        objects: observe the task objects' poses (``<name>_object_pose``) when the dataset
            has them (a tracker on a real rig: motion capture, fiducials).
        window / model: window cutting and network sizes.
        tokenizer_epochs / diffusion_epochs: passes over all windows per stage.
        batch_size, *_lr, *_weight_decay: AdamW with a cosine schedule and warm-up.
        ema_decay: exponential average of the slow policy's weights used for inference.
        val_episodes: episodes held out for validation figures (0: none).
        tokenizer_candidates: stage 1 trains this many tokenizers (other initialisations and
            batch orders) and keeps one whose decoder presses on when contact is lost, the
            most accurate of those (:func:`choose_tokenizer`; the probe of
            :func:`tactar.policy.feedback_response` on the in-contact windows): one training
            seed in two learns the copycat that retracts (``docs/policy.md``). 1: no choice.
        seed: seeds the split, the initialisation and the batches.
        resume_every_s: how often the run's state is saved to ``RUN/resume.pt`` (an
            interrupted run started again with the same settings and folder goes on from it).
        device: torch device ("cpu", "cuda").
        progress: show progress bars.
        init: fine-tune this trained policy (a RUN folder or its policy.pt) on ``dataset``
            instead of starting from random weights: its networks, window, normalisers and
            tactile PCA are kept (the dataset must have its keys), e.g. on the operator's
            corrections (``tactar export --interventions-only``).
        selection: rollout checks in stage 2 that choose the slow policy's weights
            (:class:`RolloutSelection`; off by default).
    """

    dataset: Path
    out_dir: Path
    feedback: str = "auto"
    cameras: bool = True
    objects: bool = True
    window: WindowSpec = field(default_factory=WindowSpec)
    model: ModelConfig = field(default_factory=ModelConfig)
    tokenizer_epochs: int = 100
    diffusion_epochs: int = 200
    batch_size: int = 64
    tokenizer_lr: float = 1e-3
    diffusion_lr: float = 3e-4
    tokenizer_weight_decay: float = 1e-4
    diffusion_weight_decay: float = 1e-6
    ema_decay: float = 0.995
    val_episodes: int = 1
    tokenizer_candidates: int = 1
    seed: int = 0
    device: str = "cpu"
    progress: bool = True
    resume_every_s: float = 60.0
    init: Path | None = None
    selection: RolloutSelection = field(default_factory=RolloutSelection)

    def __post_init__(self) -> None:
        for name in ("tokenizer_epochs", "diffusion_epochs"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0")
        if self.batch_size < 1:
            raise ConfigError("batch_size must be >= 1")
        if self.tokenizer_candidates < 1:
            raise ConfigError("tokenizer_candidates must be >= 1")
        if self.tokenizer_candidates > 1:
            if self.init is not None:
                raise ConfigError("--tokenizer-candidates trains each tokenizer from its own "
                                  "initialisation; --init fine-tunes the given one: use one "
                                  "candidate")
            try:
                check_probeable(self.model, self.window, "--tokenizer-candidates")
            except InputError as exc:
                raise ConfigError(f"{exc}: tokenizer candidates are chosen by that probe") \
                    from None
        if self.window.horizon % self.model.downsample:
            raise ConfigError(
                f"horizon {self.window.horizon} is not a multiple of the tokenizer's "
                f"downsample {self.model.downsample}"
            )
        halvings = 2 ** (len(self.model.down_dims) - 1)
        if (self.window.horizon // self.model.downsample) % halvings:
            raise ConfigError(
                f"the latent chunk ({self.window.horizon // self.model.downsample} steps) must "
                f"halve {len(self.model.down_dims) - 1} times in the U-Net: use a longer "
                "horizon or fewer --unet-dims"
            )


@dataclass
class TrainResult:
    """Figures of a run (also written to ``training.json``)."""

    checkpoint: Path
    episodes: int
    windows: int
    val_windows: int
    seconds: float
    tokenizer_steps: int
    diffusion_steps: int
    tokenizer_l1: float
    diffusion_loss: float
    val_tokenizer_l1: float | None = None
    val_position_error_mm: float | None = None
    tokenizer_selection: list[dict[str, Any]] = field(default_factory=list)
    """One entry per tokenizer candidate (``TrainConfig.tokenizer_candidates`` > 1)."""
    rollout_checks: list[dict[str, Any]] = field(default_factory=list)
    """One entry per rollout check of stage 2 (``TrainConfig.selection``): epoch, scores."""
    selected_epoch: int | None = None
    """The stage-2 epoch whose weights were kept (None: no checks, the last)."""
    curves: dict[str, list[float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["checkpoint"] = str(self.checkpoint)
        return d


def _tensors(w: Windows, idx: np.ndarray, device: str) -> dict[str, Any]:
    return {
        "proprio": torch.from_numpy(w.proprio[idx]).to(device),
        "actions": torch.from_numpy(w.actions[idx]).to(device),
        "feedback": torch.from_numpy(w.feedback[idx]).to(device),
        "images": {k: torch.from_numpy(v[idx]).to(device) for k, v in w.images.items()},
    }


def _normalised(w: Windows, meta: PolicyMeta) -> Windows:
    return Windows(proprio=meta.proprio_norm(w.proprio), images=w.images,
                   actions=meta.action_norm(w.actions), feedback=meta.feedback_norm(w.feedback),
                   episode=w.episode)


def _subset(w: Windows, mask: np.ndarray) -> Windows:
    return Windows(w.proprio[mask], {k: v[mask] for k, v in w.images.items()}, w.actions[mask],
                   w.feedback[mask], w.episode[mask])


def _schedule(opt: torch.optim.Optimizer, lr: float, total: int, warmup: int,
              ) -> Callable[[int], None]:
    """Warm-up then cosine decay from ``lr``, given explicitly: an optimizer state loaded on
    resume holds the scheduled rate of its step, not the base."""
    base = [lr for _ in opt.param_groups]

    def set_step(step: int) -> None:
        if step < warmup:
            f = (step + 1) / warmup
        else:
            f = 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total - warmup))))
        for g, lr in zip(opt.param_groups, base, strict=True):
            g["lr"] = lr * f

    return set_step


def _batches(n: int, batch: int, rng: np.random.Generator) -> list[np.ndarray]:
    order = rng.permutation(n)
    return [order[i: i + batch] for i in range(0, n, batch)]


def train_rdp(config: TrainConfig) -> TrainResult:
    """Run both stages; see the module docstring. Under ``torchrun`` every process runs
    this and the first writes the files (:mod:`tactar.policy._dist`). A run folder holding
    ``resume.pt`` from an interrupted run of the same configuration resumes from it."""
    dist = init_dist(config.device)
    try:
        return _train(config, dist)
    finally:
        dist.close()


def _load_init(path: Path, keys: set[str]) -> tuple[RDPModel, PolicyMeta]:
    """The policy to fine-tune; the dataset must have every key it observes and acts on."""
    model, meta = load_checkpoint(path)
    f = meta.features
    needed = {*f.proprio, *f.feedback, *f.cameras,
              *(dataset_key(Key.ROBOT_TCP_POSE, a) for a in f.arms)}
    missing = sorted(needed - keys)
    if missing:
        raise ConfigError(f"--init {path}: the dataset lacks {', '.join(missing)}, which the "
                          "policy observes (export it from the same rig)")
    return model, meta


def _train(config: TrainConfig, dist: Dist) -> TrainResult:
    t0 = time.perf_counter()
    device = dist.device
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    replay = load_replay(config.dataset, image_hw=config.model.image_hw)
    init = _load_init(config.init, set(replay.data)) if config.init is not None else None
    features = init[1].features if init else choose_features(
        set(replay.data), rate_hz=replay.rate_hz, feedback=config.feedback,
        cameras=config.cameras, objects=config.objects)
    missing_pca = [s for s in features.sensors if s not in replay.pcas]
    if missing_pca:
        raise InputError(
            f"{config.dataset}: no meta/pca for {', '.join(missing_pca)}; re-export it with "
            "this tactar version so the policy can embed live marker flow the same way"
        )
    check_task = (config.selection.resolved_task(_main_task(replay.attrs))
                  if config.selection.enabled else None)
    if check_task is not None:
        check_scene(check_task, features)  # the checks can feed this policy: before training
    window = init[1].window if init else config.window.resolved(bool(features.cameras))
    if window.anchor is not None and not window.relative:
        raise ConfigError(f"actions anchored at {window.anchor!r} need the relative trajectory; "
                          "drop --anchor or --trajectory absolute")
    windows = raw_windows(replay, features, window)
    _check_finite(windows, config.dataset)
    probe: _Probe | None = None
    if config.tokenizer_candidates > 1:
        probe = _Probe.of(replay, windows, features, window, config.dataset)
    n_val_eps = min(config.val_episodes, replay.episodes - 1)
    val_eps: NDArray[np.int64] | list[int] = (
        rng.choice(replay.episodes, size=n_val_eps, replace=False) if n_val_eps > 0 else []
    )
    is_val = np.isin(windows.episode, val_eps)
    train_w, val_w = _subset(windows, ~is_val), _subset(windows, is_val)
    meta = PolicyMeta(
        features=features, window=window, model=config.model,
        proprio_norm=Normalizer.fit(train_w.proprio),
        action_norm=Normalizer.fit(train_w.actions, include=action_range(replay, features)),
        feedback_norm=Normalizer.fit(train_w.feedback),
        latent_mean=np.zeros(config.model.latent_dim, np.float32),
        latent_std=np.ones(config.model.latent_dim, np.float32),
        pcas={s: replay.pcas[s] for s in features.sensors},
        training={"dataset": str(config.dataset), "episodes": replay.episodes,
                  "task": _main_task(replay.attrs), "policy": config.model.policy,
                  "tokenizer": config.model.tokenizer,
                  "val_episodes": [int(e) for e in val_eps], "seed": config.seed,
                  "processes": dist.world},
    )
    if init is not None:  # the policy's own networks and normalisation, tuned further
        init_meta = init[1]
        meta.model, meta.proprio_norm = init_meta.model, init_meta.proprio_norm
        meta.action_norm, meta.feedback_norm = init_meta.action_norm, init_meta.feedback_norm
        meta.pcas = init_meta.pcas
        meta.training["init"] = str(config.init)
    train_n, val_n = _normalised(train_w, meta), _normalised(val_w, meta)
    model = build_model(meta).to(device)
    if init is not None:
        model.load_state_dict(init[0].state_dict())
    out = Path(config.out_dir)
    if dist.main:
        out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "policy.pt"
    run = _Run(config, dist, rng, out / "resume.pt", every_s=config.resume_every_s)
    run.maybe_resume(model, meta)

    if model.tokenizer is not None and run.stage == "tokenizer":
        if probe is None:
            _train_tokenizer(model, train_n, meta, run)
        else:
            _choose_tokenizer(model, train_n, val_n, probe, meta, run, out)
    if run.candidates:  # also when resumed in stage 2: the checkpoint says which was kept
        meta.training["tokenizer_candidate"] = next(
            c["candidate"] for c in run.candidates if c.get("chosen"))
    model.eval()
    if run.stage == "tokenizer":
        latents = _encode_all(model, train_n, device)
        meta.latent_mean = latents.mean(axis=(0, 1)).astype(np.float32)
        meta.latent_std = np.maximum(latents.std(axis=(0, 1)), 1e-3).astype(np.float32)
        run.stage, run.epoch = "diffusion", 0
        if dist.main:
            save_checkpoint(ckpt, model, meta)
    latents = _encode_all(model, train_n, device)

    ema = _train_diffusion(model, train_n, latents, meta, run, check_task, out)
    if run.checks:
        chosen = choose_checked(run.checks)
        meta.training["selected_epoch"] = run.checks[chosen]["epoch"]
        ema = run.best or ema  # None on a process other than the first: its weights unused
    model.diffusion.load_state_dict(ema["diffusion"])
    model.cameras.load_state_dict(ema["cameras"])
    model.eval()
    result = TrainResult(
        checkpoint=ckpt, episodes=replay.episodes, windows=len(train_n), val_windows=len(val_n),
        seconds=round(time.perf_counter() - t0 + run.resumed_seconds, 2),
        tokenizer_steps=run.steps["tokenizer"], diffusion_steps=run.steps["diffusion"],
        tokenizer_l1=_mean_tail(run.curves["tokenizer_l1"]),
        diffusion_loss=_mean_tail(run.curves["diffusion_loss"]),
        tokenizer_selection=run.candidates, rollout_checks=run.checks,
        selected_epoch=meta.training.get("selected_epoch"), curves=run.curves,
    )
    if dist.main:
        save_checkpoint(ckpt, model, meta)
        if len(val_n):
            result.val_tokenizer_l1, result.val_position_error_mm = _validate(
                model, meta, val_n, config, device)
        (out / "training.json").write_text(json.dumps(result.to_dict(), indent=1))
        _plot(run.curves, out / "training.png", run.checks)
        run.finished()
    dist.barrier()
    return result


def _main_task(attrs: dict[str, Any]) -> str | None:
    tasks = [e.get("task") for e in attrs.get("episodes", []) if e.get("task") not in (None, "?")]
    return max(set(tasks), key=tasks.count) if tasks else None


def _mean_tail(values: list[float], n: int = 10) -> float:
    return float(np.mean(values[-n:])) if values else float("nan")


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", disable=not enabled, dynamic_ncols=True)


def _check_finite(w: Windows, dataset: Path) -> None:
    for name, values in (("observations", w.proprio), ("actions", w.actions),
                         ("feedback", w.feedback)):
        bad = ~np.isfinite(values)
        if bad.any():
            episodes = sorted({int(e) for e in w.episode[np.nonzero(bad.any(axis=tuple(
                range(1, bad.ndim))))[0]]})
            raise InputError(f"{dataset}: non-finite {name} in episode(s) {episodes[:10]}; "
                             "re-export without them (tactar export --episodes ...)")


class _Run:
    """Where a training run is (stage, epoch, optimisers, EMA, curves, random state), and
    its resume file: written every ``every_s`` seconds by the main process, read back by
    every process when the same configuration is started again in the same folder."""

    def __init__(self, cfg: TrainConfig, dist: Dist, rng: np.random.Generator, path: Path,
                 every_s: float = 60.0) -> None:
        self.cfg, self.dist, self.rng, self.path, self.every_s = cfg, dist, rng, path, every_s
        self.noise = torch.Generator().manual_seed(cfg.seed + 1)
        """Draws each batch's diffusion and latent noise (the same in every process)."""
        self.stage = "tokenizer"
        self.epoch = 0
        self.steps = {"tokenizer": 0, "diffusion": 0}
        self.curves: dict[str, list[float]] = {"tokenizer_l1": [], "diffusion_loss": []}
        self.optimizer: dict[str, Any] | None = None
        self.candidate = 0
        """The tokenizer candidate stage 1 is training (``tokenizer_candidates`` > 1)."""
        self.candidates: list[dict[str, Any]] = []
        """The probe and accuracy of each finished candidate."""
        self.ema: dict[str, Any] | None = None
        self.checks: list[dict[str, Any]] = []
        """The rollout checks of stage 2 so far (``TrainConfig.selection``)."""
        self.best: dict[str, Any] | None = None
        """The EMA weights of the best check so far (the first process only)."""
        self.resumed_seconds = 0.0
        self._t0 = time.perf_counter()
        self._saved = time.perf_counter()

    def fingerprint(self) -> str:
        d = asdict(self.cfg)
        for k in ("out_dir", "device", "progress", "resume_every_s"):
            d.pop(k, None)
        return json.dumps(d, sort_keys=True, default=str)

    def maybe_resume(self, model: RDPModel, meta: PolicyMeta) -> None:
        if not self.path.is_file():
            return
        blob = torch.load(self.path, map_location=self.dist.device, weights_only=True)
        if blob.get("fingerprint") != self.fingerprint():
            raise InputError(
                f"{self.path} is from a run with other settings; start in another --out "
                "folder or delete it to start over")
        model.load_state_dict(blob["model"])
        resumed = PolicyMeta.from_json(blob["meta"])
        meta.latent_mean, meta.latent_std = resumed.latent_mean, resumed.latent_std
        self.stage, self.epoch = blob["stage"], int(blob["epoch"])
        self.steps = json.loads(blob["steps"])
        self.curves = json.loads(blob["curves"])
        self.optimizer, self.ema = blob["optimizer"], blob.get("ema")
        self.candidate = int(blob.get("candidate", 0))
        self.candidates = json.loads(blob.get("candidates", "[]"))
        self.checks = json.loads(blob.get("checks", "[]"))
        self.best = blob.get("best")
        self.rng.bit_generator.state = json.loads(blob["rng"])
        self.noise.set_state(blob["noise"])
        self.resumed_seconds = float(blob["seconds"])
        if self.dist.main:
            print(f"resuming {self.path.parent}: {self.stage} stage at epoch {self.epoch}",
                  flush=True)

    def save(self, model: RDPModel, meta: PolicyMeta, optimizer: torch.optim.Optimizer,
             ema: dict[str, Any] | None, *, force: bool = False) -> None:
        now = time.perf_counter()
        if not self.dist.main or (not force and now - self._saved < self.every_s):
            return
        self._saved = now
        blob = {
            "fingerprint": self.fingerprint(), "stage": self.stage, "epoch": self.epoch,
            "steps": json.dumps(self.steps), "curves": json.dumps(self.curves),
            "model": model.state_dict(), "meta": meta.to_json(),
            "optimizer": optimizer.state_dict(), "ema": ema,
            "candidate": self.candidate, "candidates": json.dumps(self.candidates),
            "checks": json.dumps(self.checks), "best": self.best,
            "rng": json.dumps(self.rng.bit_generator.state), "noise": self.noise.get_state(),
            "seconds": self.resumed_seconds + now - self._t0,
        }
        tmp = self.path.with_name(self.path.name + ".partial")
        torch.save(blob, tmp)
        tmp.replace(self.path)

    def finished(self) -> None:
        self.path.unlink(missing_ok=True)
        for k in range(self.cfg.tokenizer_candidates):
            self.candidate_path(k).unlink(missing_ok=True)

    def candidate_path(self, k: int) -> Path:
        """Where a finished tokenizer candidate's weights wait for the choice."""
        return self.path.with_name(f"tokenizer-candidate-{k}.pt")

    def batches(self, n: int) -> list[np.ndarray]:
        return _batches(n, self.cfg.batch_size, self.rng)

    def randn(self, *shape: int) -> Tensor:
        return torch.randn(shape, generator=self.noise).to(self.dist.device)

    def randint(self, high: int, size: int) -> Tensor:
        return torch.randint(0, high, (size,), generator=self.noise).to(self.dist.device)


def _train_tokenizer(model: RDPModel, w: Windows, meta: PolicyMeta, run: _Run) -> None:
    cfg, dist = run.cfg, run.dist
    tok = model.tokenizer
    assert tok is not None
    feedback = cfg.model.uses_feedback
    train = dist.wrap(_TokenizerLoss(tok))
    opt = _adamw(tok.parameters(), cfg.tokenizer_lr, cfg.tokenizer_weight_decay)
    if run.optimizer is not None:
        opt.load_state_dict(run.optimizer)
        run.optimizer = None
    per_epoch = math.ceil(len(w) / cfg.batch_size)
    total = per_epoch * cfg.tokenizer_epochs
    done = run.candidate * total  # the steps of the candidates before this one
    set_lr = _schedule(opt, cfg.tokenizer_lr, total, warmup=min(100, total // 10 + 1))
    c = tok.config
    tok.train()
    desc = "stage 1/2 tokenizer"
    if cfg.tokenizer_candidates > 1:
        desc += f" {run.candidate + 1}/{cfg.tokenizer_candidates}"
    curve = run.curves.setdefault(_candidate_curve(run), [])
    with _progress(total, desc, cfg.progress and dist.main) as bar:
        bar.update(run.steps["tokenizer"] - done)
        while run.epoch < cfg.tokenizer_epochs:
            epoch_l1 = []
            for idx in run.batches(len(w)):
                eps = run.randn(len(idx), c.latent_steps, c.latent_dim)
                part = dist.part(len(idx))
                b = _tensors(w, idx[part], dist.device)
                set_lr(run.steps["tokenizer"] - done)
                losses = train(b["actions"], b["feedback"] if feedback else None, eps[part])
                share = losses["loss"].sum() * (dist.world / len(idx))
                opt.zero_grad(set_to_none=True)
                share.backward()
                nn.utils.clip_grad_norm_(tok.parameters(), 1.0)
                opt.step()
                run.steps["tokenizer"] += 1
                epoch_l1.append(float(dist.sum(losses["l1"].sum())) / len(idx))
                bar.update(1)
            curve.append(float(np.mean(epoch_l1)))
            bar.set_postfix(l1=f"{curve[-1]:.4f}")
            run.epoch += 1
            run.save(model, meta, opt, None)


def _candidate_curve(run: _Run) -> str:
    return ("tokenizer_l1" if run.cfg.tokenizer_candidates == 1
            else f"tokenizer_l1/{run.candidate}")


@dataclass(frozen=True)
class _Probe:
    """What the feedback probe reads to judge a tokenizer candidate: every raw window and the
    TCP force at its action steps."""

    windows: Windows
    force: NDArray[np.float64]

    @classmethod
    def of(cls, replay: ReplayData, windows: Windows, features: FeatureSpec,
           window: WindowSpec, dataset: Path) -> _Probe:
        """Stops before any training when the dataset cannot be probed."""
        force = window_force(replay, features.arms[0], window.horizon,
                             f"{dataset} (--tokenizer-candidates)")
        if not len(in_contact_windows(force, PROBE_CONTACT_N)):
            raise InputError(f"{dataset}: no window stays in contact (> {PROBE_CONTACT_N:g} N) "
                             "through its chunk, so the probe that chooses among tokenizer "
                             "candidates has nothing to read; train with one candidate")
        return cls(windows, force)


PROBE_CONTACT_N = 3.0
"""The force that counts as contact when tokenizer candidates are probed (N)."""


def choose_tokenizer(candidates: list[dict[str, Any]]) -> int:
    """Of the candidates whose decoder presses on when the feedback says contact is lost
    (``lost_contact_mm`` <= 0), the one with the lowest reconstruction error (``l1``); when
    every one retracts, the one that retracts least. Reactivity first, because a decoder
    that retracts loses the contact the task needs, however accurate it is."""
    if not candidates:
        raise ValueError("no tokenizer candidates to choose from")
    pressing = [i for i, c in enumerate(candidates) if c["lost_contact_mm"] <= 0.0]
    if pressing:
        return min(pressing, key=lambda i: candidates[i]["l1"])
    return min(range(len(candidates)), key=lambda i: candidates[i]["lost_contact_mm"])


def _choose_tokenizer(model: RDPModel, train_w: Windows, val_w: Windows, probe: _Probe,
                      meta: PolicyMeta, run: _Run, out: Path) -> None:
    """Stage 1 with several candidates: each trained from its own initialisation, probed and
    kept on disk (a resumed run goes on with the candidate it stopped in), then the chosen one
    loaded into ``model``."""
    cfg, dist = run.cfg, run.dist
    tok = model.tokenizer
    assert tok is not None
    kept: dict[int, dict[str, Tensor]] = {}
    while run.candidate < cfg.tokenizer_candidates:
        k = run.candidate
        if k > 0 and run.epoch == 0:  # a fresh start: candidate 0 is the model as built
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(cfg.seed + 7919 * k)
                fresh = build_model(meta).tokenizer
            assert fresh is not None
            tok.load_state_dict(fresh.state_dict())
        _train_tokenizer(model, train_w, meta, run)
        scored = val_w if len(val_w) else train_w
        r = tokenizer_response(tok, meta, probe.windows, probe.force,
                               contact_n=PROBE_CONTACT_N, source=str(cfg.dataset))
        run.candidates.append({
            "candidate": k, "lost_contact_mm": round(r.lost_contact_mm, 3),
            "along_mm": r.along_mm[r.scales.index(0.0)].round(3).tolist(),
            "steps": list(r.steps), "windows": r.windows,
            "l1": round(_tokenizer_l1(tok, scored, cfg.model.uses_feedback, dist.device), 5),
            "l1_on": "held out" if len(val_w) else "training",
        })
        kept[k] = copy.deepcopy(tok.state_dict())
        if dist.main:
            torch.save(kept[k], run.candidate_path(k))
        run.candidate, run.epoch = k + 1, 0
    chosen = choose_tokenizer(run.candidates)
    for c in run.candidates:
        c["chosen"] = c["candidate"] == chosen
    state = kept.get(chosen)
    if state is None:  # trained before this run was resumed
        state = torch.load(run.candidate_path(chosen), map_location=dist.device,
                           weights_only=True)
    tok.load_state_dict(state)
    run.curves["tokenizer_l1"] = run.curves[f"tokenizer_l1/{chosen}"]
    if dist.main:
        print(f"{out}: tokenizer candidate {chosen} of {cfg.tokenizer_candidates} chosen "
              "(lost contact: " + ", ".join(
                  f"{c['candidate']}: {c['lost_contact_mm']:+.1f} mm" for c in run.candidates)
              + "; > 0 retracts)", flush=True)


@torch.no_grad()
def _tokenizer_l1(tok: AsymmetricTokenizer, w: Windows, feedback: bool, device: str,
                  max_windows: int = 1024) -> float:
    """Mean normalised reconstruction error of ``w``'s action chunks (posterior mean)."""
    idx = np.linspace(0, len(w) - 1, min(len(w), max_windows)).astype(int)
    b = _tensors(w, idx, device)
    was_training = tok.training
    tok.eval()
    recon = tok.decode(tok.encode(b["actions"])[0], b["feedback"] if feedback else None)
    tok.train(was_training)
    return float((recon - b["actions"]).abs().mean())


class _TokenizerLoss(nn.Module):
    """The tokenizer's per-chunk losses as a module (what DDP wraps in stage 1)."""

    def __init__(self, tokenizer: AsymmetricTokenizer) -> None:
        super().__init__()
        self.tokenizer = tokenizer

    def forward(self, actions: Tensor, feedback: Tensor | None, eps: Tensor) -> Any:
        return self.tokenizer.loss_per_sample(actions, feedback, eps=eps)


class _SlowPolicyLoss(nn.Module):
    """The slow policy's per-chunk loss, observation encoder included (DDP in stage 2)."""

    def __init__(self, model: RDPModel) -> None:
        super().__init__()
        self.diffusion = model.diffusion
        self.cameras = model.cameras
        self._condition = model.condition

    def forward(self, proprio: Tensor, images: dict[str, Tensor], z0: Tensor, noise: Tensor,
                k: Tensor) -> Tensor:
        cond = self._condition(proprio, images)
        return self.diffusion.loss_per_sample(z0, cond, noise=noise, k=k)


@torch.no_grad()
def _encode_all(model: RDPModel, w: Windows, device: str) -> np.ndarray:
    """What the slow policy learns to sample: each chunk's latent (RDP) or the chunk's
    normalised actions themselves (Diffusion Policy)."""
    if model.tokenizer is None:
        return np.asarray(w.actions, dtype=np.float32)
    out = []
    for i in range(0, len(w), 512):
        a = torch.from_numpy(w.actions[i: i + 512]).to(device)
        out.append(model.tokenizer.encode(a)[0].cpu().numpy())
    return np.concatenate(out).astype(np.float32)


def _train_diffusion(model: RDPModel, w: Windows, latents: np.ndarray, meta: PolicyMeta,
                     run: _Run, check_task: str | None, out: Path) -> dict[str, Any]:
    cfg, dist = run.cfg, run.dist
    z_all = (latents - meta.latent_mean) / meta.latent_std
    params = [*model.diffusion.parameters(), *model.cameras.parameters()]
    train = dist.wrap(_SlowPolicyLoss(model))
    opt = _adamw(params, cfg.diffusion_lr, cfg.diffusion_weight_decay)
    ema: dict[str, Any] = {"diffusion": copy.deepcopy(model.diffusion.state_dict()),
                           "cameras": copy.deepcopy(model.cameras.state_dict())}
    if run.optimizer is not None:
        opt.load_state_dict(run.optimizer)
        run.optimizer = None
    if run.ema is not None:
        ema = run.ema
        run.ema = None
    per_epoch = math.ceil(len(w) / cfg.batch_size)
    total = per_epoch * cfg.diffusion_epochs
    set_lr = _schedule(opt, cfg.diffusion_lr, total, warmup=min(500, total // 10 + 1))
    shape = z_all.shape[1:]
    train_steps = model.diffusion.config.train_steps
    model.diffusion.train()
    model.cameras.train()
    with _progress(total, "stage 2/2 slow policy", cfg.progress and dist.main) as bar:
        bar.update(run.steps["diffusion"])
        while run.epoch < cfg.diffusion_epochs:
            epoch = []
            for idx in run.batches(len(w)):
                noise = run.randn(len(idx), *shape)
                k = run.randint(train_steps, len(idx))
                part = dist.part(len(idx))
                b = _tensors(w, idx[part], dist.device)
                z0 = torch.from_numpy(z_all[idx[part]]).to(dist.device)
                set_lr(run.steps["diffusion"])
                losses = train(b["proprio"], b["images"], z0, noise[part], k[part])
                share = losses.sum() * (dist.world / len(idx))
                opt.zero_grad(set_to_none=True)
                share.backward()
                nn.utils.clip_grad_norm_(params, 1.0)
                opt.step()
                run.steps["diffusion"] += 1
                step = run.steps["diffusion"]
                decay = min(cfg.ema_decay, (1 + step) / (10 + step))
                _ema_update(ema["diffusion"], model.diffusion.state_dict(), decay)
                _ema_update(ema["cameras"], model.cameras.state_dict(), decay)
                epoch.append(float(dist.sum(losses.sum())) / len(idx))
                bar.update(1)
            run.curves["diffusion_loss"].append(float(np.mean(epoch)))
            bar.set_postfix(loss=f"{run.curves['diffusion_loss'][-1]:.4f}")
            run.epoch += 1
            if check_task is not None and dist.main and cfg.selection.due(
                    run.epoch, cfg.diffusion_epochs):
                _check(model, meta, ema, run, check_task, out, bar)
            run.save(model, meta, opt, ema)
    return {**ema, "steps": run.steps["diffusion"]}


def _check(model: RDPModel, meta: PolicyMeta, ema: dict[str, Any], run: _Run, task: str,
           out: Path, bar: Any) -> None:
    """One rollout check of the EMA weights; the best so far is kept in ``run.best``."""
    sel = run.cfg.selection
    check = {"epoch": run.epoch, **run_check(model, meta, ema, sel, task,
                                             out / "rollout-check.pt", run.dist.device)}
    run.checks.append(check)
    best = choose_checked(run.checks) == len(run.checks) - 1
    if best:
        run.best = copy.deepcopy({k: ema[k] for k in ("diffusion", "cameras")})
    bar.write(f"rollout check, epoch {run.epoch}: {task} ({sel.variation}, seeds {sel.seed}-"
              f"{sel.seed + sel.episodes - 1}) score {check['mean_score']:.2f}, peak force "
              f"{check['max_force_n']:.0f} N{'  <- best so far' if best else ''}",
              file=sys.stderr)


def _adamw(params: Any, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """AdamW over all tensors at once: on a CPU torch defaults to one tensor at a time,
    about twice as slow for the same (bit for bit) update."""
    return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, foreach=True)


@torch.no_grad()
def _ema_update(avg: dict[str, Tensor], new: dict[str, Tensor], decay: float) -> None:
    floats = []
    for k, v in new.items():
        if v.dtype.is_floating_point:
            floats.append(k)
        else:
            avg[k].copy_(v)
    if floats:  # one call over every tensor (the same arithmetic as one mul_ and add_ each)
        averaged = [avg[k] for k in floats]
        torch._foreach_mul_(averaged, decay)
        torch._foreach_add_(averaged, [new[k].detach() for k in floats], alpha=1 - decay)


@torch.no_grad()
def _validate(model: RDPModel, meta: PolicyMeta, w: Windows, cfg: TrainConfig, device: str,
              max_windows: int = 256) -> tuple[float, float]:
    """Tokenizer L1 (normalised) and the whole policy's TCP position error (mm) on held-out
    windows: slow sample from the observations, fast decode with the true feedback."""
    idx = np.linspace(0, len(w) - 1, min(len(w), max_windows)).astype(int)
    b = _tensors(w, idx, device)
    tok = model.tokenizer
    feedback = b["feedback"] if cfg.model.uses_feedback else None
    l1 = 0.0 if tok is None else _tokenizer_l1(tok, w, cfg.model.uses_feedback, device,
                                               max_windows)
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    z = model.diffusion.sample(model.condition(b["proprio"], b["images"]), generator=gen)
    z = z * torch.from_numpy(meta.latent_std).to(z) + torch.from_numpy(meta.latent_mean).to(z)
    chunk = z if tok is None else tok.decode(z, feedback)
    pred = meta.action_norm.inverse(chunk.cpu().numpy())
    true = meta.action_norm.inverse(b["actions"].cpu().numpy())
    pos = [slice(10 * i, 10 * i + 3) for i in range(len(meta.features.arms))]
    err = np.concatenate([np.linalg.norm(pred[..., s] - true[..., s], axis=-1).ravel()
                          for s in pos])
    return l1, float(np.mean(err) * 1000.0)


def _plot(curves: dict[str, list[float]], path: Path,
          checks: list[dict[str, Any]] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for ax, (key, title) in zip(axes, (("tokenizer_l1", "stage 1: tokenizer L1 (normalised)"),
                                       ("diffusion_loss", "stage 2: diffusion loss (MSE)")),
                                strict=True):
        values = curves.get(key, [])
        if values:
            ax.plot(np.arange(1, len(values) + 1), values)
            ax.set_yscale("log")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    if checks:  # the rollout checks beside the loss they did not follow
        score = axes[1].twinx()
        score.plot([c["epoch"] for c in checks], [c["mean_score"] for c in checks], "o-",
                   color="tab:green", label="rollout score")
        score.set_ylim(-0.05, 1.05)
        score.set_ylabel("rollout score", color="tab:green", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
