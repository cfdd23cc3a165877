"""``tactar bench learning``: the paper's comparison in the simulator (its Tables I-IV).

Per task: scripted demonstrations (``tactar record --sim``), one zarr export, then one
training run per policy variant and an evaluation of each on unseen seeds under every
variation (none, before-contact, after-contact). The variants are the paper's:

* ``rdp``: Reactive Diffusion Policy (asymmetric tokenizer, tactile feedback, relative
  trajectory);
* ``dp``: Diffusion Policy, the baseline (the same observations, the action chunk sampled
  directly and executed open loop);
* ``rdp-symmetric``: RDP with a plain VAE tokenizer (no feedback in the decoder);
* ``rdp-force``: RDP with the TCP wrench as the fast feedback instead of touch;
* ``rdp-absolute``: RDP with world-frame (absolute) actions;
* ``rdp-small-latent``: RDP whose latent carries less of the chunk (2 numbers per 8 steps
  instead of 8 per 4), so the decoder takes the rest from the feedback (``docs/policy.md``,
  "Does the fast policy react the right way?");
* ``rdp-small-latent-symmetric``: its ablation: the same small latent, a plain VAE
  tokenizer (the decoder gets no feedback, so what the latent cannot carry is lost).

Everything is written under ``out/<task>/`` and reused when it is already there (a stopped
run goes on where it stopped; a training resumes from its ``resume.pt``), but only for the
load that made it: each task folder and each training folder keeps the settings it was made
with in ``bench-load.json``, and a run with other settings (more demonstrations, other
epochs, ...) stops with an error naming them rather than reuse work that does not answer it.
An evaluation is redone when the number of seeds changed. The tables go to
``out/results.md`` and ``out/results.json`` and a bar chart to ``out/results.png``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tactar.bench._result import BenchResult
from tactar.bench._util import Figure, machine_reference_us
from tactar.errors import ConfigError

if TYPE_CHECKING:  # the policy package imports torch: only when a training runs
    from tactar.policy import TrainConfig

VARIANTS: dict[str, dict[str, Any]] = {
    "rdp": {},
    "dp": {"policy": "dp"},
    "rdp-symmetric": {"tokenizer": "symmetric"},
    "rdp-force": {"feedback": "force"},
    "rdp-absolute": {"relative": False},
    "rdp-small-latent": {"latent_dim": 2, "downsample": 8},
    "rdp-small-latent-symmetric": {"latent_dim": 2, "downsample": 8, "tokenizer": "symmetric"},
}
VARIATION_NAMES = ("none", "before-contact", "after-contact")
SCORE_TARGETS = {"peel": 0.8, "wipe": 0.8, "lift": 0.6}
"""Mean score RDP must reach without perturbation (issue 11)."""
MARGIN_AFTER_CONTACT = 0.3
"""RDP must beat DP by this much after contact (the paper: 0.79-0.88 vs 0.19 on peel)."""
NOT_JUDGED = ("dp", "rdp-symmetric", "rdp-absolute", "rdp-small-latent-symmetric")
"""The baseline and the ablations meant to lose: no target figures of their own."""


@dataclass(frozen=True)
class LearningLoad:
    """What the benchmark runs.

    Attributes:
        tasks: sim tasks.
        out: results folder (reused: finished parts are not redone).
        demos: scripted demonstrations per task (seeds 0 .. demos - 1).
        demo_variations: the perturbation each demonstration is recorded under, in turn
            (demonstration k gets ``demo_variations[k % len]``): with "after-contact" among
            them the data shows the expert following the object when it moves in contact.
        push_m: DART-style pushes of the expert's targets (``tactar record --push``).
        push_in_contact: "any", "across" or "along" (``tactar record --push-in-contact``).
        push_lift_m: with "along", one lift off the pressed surface per demonstration, by
            up to this much (``tactar record --push-lift``); 0: none.
        placement: "random" (each demonstration's objects placed from its seed) or
            "stratified" (the demonstrations cover the placement ranges evenly:
            ``tactar record --placement stratified``); the evaluation seeds are random.
        seeds: evaluation episodes per variant and variation (seeds 1000 ...).
        variants: keys of :data:`VARIANTS`.
        variations: the test-time perturbations.
        tokenizer_epochs / diffusion_epochs / batch_size / unet_dims: training.
        cameras: record and use the wrist camera.
        tcp_obs: the observed TCP poses of every training, as ``tactar train --tcp-obs``:
            "relative" (to the last observation), "world", or "auto" (relative with cameras).
        anchors: per task, the tracked object its relative actions are anchored at
            (``tactar train --anchor``) instead of the TCP, e.g. ``{"wipe": "vase"}``;
            ``"vase@0.18"``: only within 0.18 m of it (``--anchor-within``).
        train_seed: seeds every training (another seed gives another training of the same
            protocol: the spread between trainings).
        tokenizer_candidates: tokenizers stage 1 trains for each RDP variant whose decoder
            the feedback probe can read, keeping one that presses on when contact is lost
            (``tactar train --tokenizer-candidates``); the other variants train one.
        select_rollouts / select_every: every training (DP's too) keeps the slow-policy
            weights that score best in this many check episodes of the task (seeds 500 ...)
            every this many stage-2 epochs (``tactar train --select-rollouts``); 0: the last.
        device: torch device.
    """

    tasks: tuple[str, ...] = ("peel", "wipe")
    out: Path = Path("results")
    demos: int = 20
    demo_variations: tuple[str, ...] = ("none",)
    push_m: float = 0.008
    push_in_contact: str = "any"
    push_lift_m: float = 0.0
    placement: str = "random"
    seeds: int = 10
    variants: tuple[str, ...] = tuple(VARIANTS)
    variations: tuple[str, ...] = VARIATION_NAMES
    tokenizer_epochs: int = 100
    diffusion_epochs: int = 200
    batch_size: int = 64
    unet_dims: tuple[int, ...] = (64, 128)
    horizon: int = 32
    cameras: bool = False
    tcp_obs: str = "auto"
    anchors: dict[str, str] = field(default_factory=dict)
    train_seed: int = 0
    tokenizer_candidates: int = 1
    select_rollouts: int = 0
    select_every: int = 25
    device: str = "cpu"
    progress: bool = True


@dataclass
class _Cell:
    mean: float
    std: float
    scores: list[float] = field(default_factory=list)


LOAD_FILE = "bench-load.json"


def _claim(folder: Path, key: dict[str, Any]) -> None:
    """Mark ``folder`` as made by ``key``, or stop if it was made by another load."""
    path = folder / LOAD_FILE
    key = json.loads(json.dumps(key))  # tuples -> lists, as read back
    if path.is_file():
        old = json.loads(path.read_text())

        def shown(d: dict[str, Any], k: str) -> str:
            return repr(d[k]) if k in d else "(default)"

        # both ways: a key only one of them has (a non-default setting) differs too
        changed = [f"{k} {shown(old, k)} -> {shown(key, k)}" for k in (*key, *old.keys() - key)
                   if old.get(k) != key.get(k)]
        if changed:
            raise ConfigError(
                f"{folder} holds the work of another load ({'; '.join(changed)}): give a "
                f"fresh --out, or delete {folder} to redo it")
        return
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(key, indent=1))


def _recording_key(load: LearningLoad) -> dict[str, Any]:
    return {"demos": load.demos, "demo_variations": load.demo_variations,
            "push_m": load.push_m, "push_in_contact": load.push_in_contact,
            "cameras": load.cameras,
            **({"push_lift_m": load.push_lift_m} if load.push_lift_m else {}),
            **({"placement": load.placement} if load.placement != "random" else {})}


def _training_key(task: str, variant: str, load: LearningLoad) -> dict[str, Any]:
    return {"variant": variant, "tokenizer_epochs": load.tokenizer_epochs,
            "diffusion_epochs": load.diffusion_epochs, "batch_size": load.batch_size,
            "unet_dims": load.unet_dims, "horizon": load.horizon,
            "anchor": load.anchors.get(task), "train_seed": load.train_seed,
            **({"tcp_obs": load.tcp_obs} if load.tcp_obs != "auto" else {}),
            **({"tokenizer_candidates": candidates}
               if (candidates := _candidates(task, variant, load)) > 1 else {}),
            **({"select_rollouts": load.select_rollouts, "select_every": load.select_every}
               if load.select_rollouts else {})}


def _candidates(task: str, variant: str, load: LearningLoad) -> int:
    """Tokenizer candidates for ``variant``: one where the probe cannot read its decoder."""
    v = VARIANTS[variant]
    probeable = (v.get("policy", "rdp") == "rdp" and v.get("tokenizer") != "symmetric"
                 and v.get("relative", True) and task not in load.anchors)
    return load.tokenizer_candidates if probeable else 1


def _demos(task: str, load: LearningLoad, folder: Path) -> Path:
    from tactar.record import SimRecordConfig, record_sim_episodes
    from tactar.sim.tasks import placement_design

    _claim(folder, _recording_key(load))
    rec = folder / "demos"
    done = len(list(rec.glob("*.mcap"))) if rec.is_dir() else 0
    design = placement_design(task, load.demos, load.placement)  # as tactar record --seed 0
    for seed in range(done, load.demos):  # one call per seed: each has its own variation
        record_sim_episodes(SimRecordConfig(
            task=task, episodes=1, seed=seed, out_dir=rec,
            variation=load.demo_variations[seed % len(load.demo_variations)],
            cameras=load.cameras, tactile_images=False, push_m=load.push_m,
            push_in_contact=load.push_in_contact, push_lift_m=load.push_lift_m,
            placements=None if design is None else (design[seed],)))
    return rec


def _dataset(rec: Path, folder: Path) -> Path:
    from tactar.export import ExportConfig, export_zarr

    data = folder / "data.zarr"
    if not (data / ".zgroup").is_file():
        export_zarr(rec, data, ExportConfig(progress=False, overwrite=True))
    return data


def _train(task: str, variant: str, data: Path, run: Path, load: LearningLoad,
           ) -> dict[str, Any]:
    from tactar.policy import train_rdp

    _claim(run, _training_key(task, variant, load))
    done = run / "training.json"
    if done.is_file() and (run / "policy.pt").is_file():
        return json.loads(done.read_text())
    return train_rdp(train_config(task, variant, data, run, load)).to_dict()


def train_config(task: str, variant: str, data: Path, run: Path, load: LearningLoad,
                 ) -> TrainConfig:
    """The training of ``variant`` (a key of :data:`VARIANTS`): what ``tactar train`` gets
    from the same options."""
    from tactar.policy import TCP_OBS, ModelConfig, RolloutSelection, TrainConfig, WindowSpec

    v = VARIANTS[variant]
    relative = v.get("relative", True)
    model = {k: v[k] for k in ("policy", "tokenizer", "latent_dim", "downsample") if k in v}
    return TrainConfig(
        dataset=data, out_dir=run, feedback=v.get("feedback", "auto"), cameras=load.cameras,
        window=WindowSpec(horizon=load.horizon, relative=relative,
                          relative_obs=TCP_OBS[load.tcp_obs],
                          **(_anchor(load.anchors.get(task)) if relative else {})),
        model=ModelConfig(down_dims=load.unet_dims, **model),
        tokenizer_epochs=load.tokenizer_epochs, diffusion_epochs=load.diffusion_epochs,
        batch_size=load.batch_size, seed=load.train_seed,
        tokenizer_candidates=_candidates(task, variant, load), device=load.device,
        progress=load.progress,
        selection=RolloutSelection(episodes=load.select_rollouts,
                                   every_epochs=load.select_every, task=task),
    )


def parse_anchor(spec: str) -> tuple[str, float | None]:
    """``"vase"`` -> ("vase", None); ``"vase@0.18"`` -> ("vase", 0.18): the object whose frame
    relative actions are in, and the distance (m) within which it is (``--anchor-within``)."""
    name, at, within = spec.partition("@")
    if not at:
        return name.strip(), None
    try:
        distance = float(within)
    except ValueError:
        distance = float("nan")
    if not name.strip() or not distance > 0:
        raise ConfigError(f"an anchor is an object, or object@distance in m (vase@0.18), "
                          f"got {spec!r}")
    return name.strip(), distance


def _anchor(spec: str | None) -> dict[str, Any]:
    if spec is None:
        return {}
    name, within = parse_anchor(spec)
    return {"anchor": name, "anchor_within": within}


def _anchor_text(spec: str) -> str:
    name, within = parse_anchor(spec)
    where = name if within is None else f"{name} within {within:g} m of it (the TCP elsewhere)"
    return where + ", each chunk started where the last one ended (tactar eval --rebase-steps)"


def _evaluate(task: str, run: Path, variation: str, load: LearningLoad) -> _Cell:
    from tactar.policy import EvalConfig, evaluate_in_sim

    path = run / f"eval-{variation}.json"
    d = json.loads(path.read_text()) if path.is_file() else None
    if d is None or len(d["scores"]) != load.seeds:
        d = evaluate_in_sim(EvalConfig(checkpoint=run, task=task, episodes=load.seeds,
                                       seed=1000, variation=variation, device=load.device,
                                       progress=load.progress)).to_dict()
        path.write_text(json.dumps(d, indent=1))
    return _Cell(float(d["mean_score"]), float(d.get("std_score", np.std(d["scores"]))),
                 [float(s) for s in d["scores"]])


def _markdown(table: dict[str, dict[str, dict[str, _Cell]]], trained: dict[str, Any],
              load: LearningLoad) -> str:
    how = [f"recorded in turn under {', '.join(load.demo_variations)}"
           ] if load.demo_variations != ("none",) else []
    if load.placement == "stratified":
        how.append("their objects placed to cover the placement ranges evenly")
    if load.push_m:
        how.append(f"pushed by up to {load.push_m * 1000:g} mm"
                   + {"across": ", only across the tool in contact",
                      "along": ", only along the tool in contact"}.get(load.push_in_contact, "")
                   + (f", lifting it off by up to {load.push_lift_m * 1000:g} mm"
                      if load.push_lift_m else ""))
    lines = [f"Mean +- std of the task score over {load.seeds} unseen seeds (1000 and up); "
             f"{load.demos} scripted demonstrations per task"
             + (f" ({'; '.join(how)})" if how else "") + ", "
             f"{load.tokenizer_epochs} + {load.diffusion_epochs} epochs, "
             f"U-Net {','.join(map(str, load.unet_dims))}, "
             f"{'with' if load.cameras else 'without'} the wrist camera"
             + {"relative": ", the TCP poses observed relative to the last one",
                "world": ", the TCP poses observed in the world frame"}.get(load.tcp_obs, "")
             + "".join(f"; {t}'s relative actions anchored at the {_anchor_text(o)}"
                       for t, o in load.anchors.items() if t in load.tasks)
             + (f"; each training (DP's too) keeps the slow-policy weights that scored best "
                f"in {load.select_rollouts} check episodes (seeds 500 and up) every "
                f"{load.select_every} epochs" if load.select_rollouts else "")
             + (f"; training seed {load.train_seed}" if load.train_seed else "") + ".", ""]
    for task, rows in table.items():
        lines += [f"### {task}", "",
                  "| policy | " + " | ".join(load.variations) + " | training |",
                  "|---|" + "---|" * (len(load.variations) + 1)]
        for variant, cells in rows.items():
            t = trained[task][variant]
            lines.append(f"| {variant} | " + " | ".join(
                f"{cells[v].mean:.2f} +- {cells[v].std:.2f}" for v in load.variations)
                + f" | {t['seconds'] / 60:.1f} min, {t.get('val_position_error_mm') or 0:.1f} mm"
                + (f", epoch {t['selected_epoch']} kept" if t.get("selected_epoch") else "")
                + " |")
        lines.append("")
    return "\n".join(lines)


def _plot(table: dict[str, dict[str, dict[str, _Cell]]], load: LearningLoad,
          path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(table), figsize=(5 * len(table), 3.4), squeeze=False)
    for ax, (task, rows) in zip(axes[0], table.items(), strict=True):
        width = 0.8 / max(1, len(rows))
        x = np.arange(len(load.variations))
        for i, (variant, cells) in enumerate(rows.items()):
            ax.bar(x + i * width, [cells[v].mean for v in load.variations], width,
                   yerr=[cells[v].std for v in load.variations], label=variant, capsize=2)
        ax.set_xticks(x + width * (len(rows) - 1) / 2, load.variations)
        ax.set_ylim(0, 1.05)
        ax.set_title(task)
        ax.set_ylabel("task score")
        ax.grid(axis="y", alpha=0.3)
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(load: LearningLoad | None = None) -> BenchResult:
    """Record, export, train and evaluate (what exists under ``out`` is reused)."""
    load = load or LearningLoad()
    unknown = [v for v in load.variants if v not in VARIANTS]
    if unknown:
        raise ConfigError(f"unknown variant(s) {unknown}; use {', '.join(VARIANTS)}")
    from tactar.policy import TCP_OBS  # torch: every run trains or evaluates
    from tactar.sim.tasks import PLACEMENTS

    if load.tcp_obs not in TCP_OBS:
        raise ConfigError(f"unknown --tcp-obs {load.tcp_obs!r}; use {', '.join(TCP_OBS)}")
    if load.placement not in PLACEMENTS:
        raise ConfigError(f"--placement must be random or stratified, got {load.placement!r}")
    odd = [v for v in (*load.variations, *load.demo_variations) if v not in VARIATION_NAMES]
    if odd or not load.demo_variations:
        raise ConfigError(f"unknown or no variation(s) {odd}; use {', '.join(VARIATION_NAMES)}")
    reference_us = machine_reference_us()
    t0 = time.perf_counter()
    out = Path(load.out)
    table: dict[str, dict[str, dict[str, _Cell]]] = {}
    trained: dict[str, dict[str, Any]] = {}
    for task in load.tasks:
        folder = out / task
        data = _dataset(_demos(task, load, folder), folder)
        table[task], trained[task] = {}, {}
        for variant in load.variants:
            run_dir = folder / variant
            trained[task][variant] = _train(task, variant, data, run_dir, load)
            table[task][variant] = {v: _evaluate(task, run_dir, v, load)
                                    for v in load.variations}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(_markdown(table, trained, load))
    data_out = {"load": {k: (str(v) if isinstance(v, Path) else v)
                         for k, v in asdict(load).items()},
                "tables": {t: {p: {v: asdict(c) for v, c in cells.items()}
                               for p, cells in rows.items()} for t, rows in table.items()},
                "training": trained, "seconds": round(time.perf_counter() - t0, 1)}
    (out / "results.json").write_text(json.dumps(data_out, indent=1, default=str))
    _plot(table, load, out / "results.png")
    figures: list[Figure] = []
    for task, rows in table.items():
        for variant in (v for v in rows if v not in NOT_JUDGED):  # each RDP against the targets
            name = "RDP" if variant == "rdp" else variant
            if "none" in load.variations:
                figures.append(Figure(f"{task}: {name} mean score, no perturbation",
                                      rows[variant]["none"].mean, SCORE_TARGETS.get(task, 0.8),
                                      "", higher=True))
            if "dp" in rows and "after-contact" in load.variations:
                gap = rows[variant]["after-contact"].mean - rows["dp"]["after-contact"].mean
                figures.append(Figure(f"{task}: {name} - DP after contact", gap,
                                      MARGIN_AFTER_CONTACT, "", higher=True))
    notes = [f"tables: {out / 'results.md'}, {out / 'results.json'}, plot {out / 'results.png'}",
             *_markdown(table, trained, load).splitlines()]
    return BenchResult(
        title=(f"learning benchmark: {', '.join(load.tasks)}; variants "
               f"{', '.join(load.variants)}; {load.demos} demos, {load.seeds} seeds per cell; "
               f"{os.cpu_count()} cores, {load.device}"),
        figures=figures, notes=notes, data=data_out, reference_us=reference_us)
