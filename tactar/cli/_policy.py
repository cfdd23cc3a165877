"""``tactar train`` and ``tactar eval``: parse and delegate to :mod:`tactar.policy`."""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated

import typer

JsonOpt = Annotated[bool, typer.Option("--json", help="also print the result as one JSON line")]
SelectRolloutsOpt = Annotated[int, typer.Option(
    help="choose the slow policy's weights by rollouts: every --select-every epochs of stage 2 "
         "run this many episodes of the task in the simulator and keep the best-scoring "
         "weights (0: keep the last)")]
SelectEveryOpt = Annotated[int, typer.Option(help="stage-2 epochs between rollout checks")]


def _default_run_dir() -> Path:
    return Path("runs") / f"rdp-{datetime.now(UTC).strftime('%Y%m%d-%H%M%S')}"


def _dims(text: str) -> tuple[int, ...]:
    from tactar.errors import ConfigError

    try:
        dims = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--unet-dims must look like 64,128, got {text!r}") from None
    if not dims or min(dims) < 8:
        raise ConfigError(f"--unet-dims must be widths of at least 8, got {text!r}")
    return dims


def register(app: typer.Typer) -> None:
    @app.command("train")
    def train(
        dataset: Annotated[Path, typer.Argument(help="zarr export (tactar export --to zarr)")],
        out: Annotated[Path | None, typer.Option(
            "--out", help="run folder [default: runs/rdp-<UTC time>]")] = None,
        feedback: Annotated[str, typer.Option(
            help="fast-policy input: tactile, force or auto")] = "auto",
        cameras: Annotated[bool, typer.Option(
            "--cameras/--no-cameras", help="use the dataset's camera images")] = True,
        objects: Annotated[bool, typer.Option(
            "--objects/--no-objects",
            help="observe the task objects' poses when the dataset has them")] = True,
        policy: Annotated[str, typer.Option(
            help="rdp (Reactive Diffusion Policy) or dp (Diffusion Policy, the baseline)")
        ] = "rdp",
        tokenizer: Annotated[str, typer.Option(
            help="rdp's tokenizer: asymmetric (reads the feedback) or symmetric (ablation)")
        ] = "asymmetric",
        trajectory: Annotated[str, typer.Option(
            help="actions relative to the TCP at the last observation, or absolute (ablation)")
        ] = "relative",
        anchor: Annotated[str | None, typer.Option(
            help="relative actions in the frame of this tracked object (its <name>_object_pose, "
                 "e.g. vase) instead of the TCP's")] = None,
        anchor_within: Annotated[float | None, typer.Option(
            help="with --anchor: the object's frame only while the TCP is within this "
                 "distance (m) of the object's origin, the TCP's elsewhere (a first phase on "
                 "another object, e.g. wipe's grasp of the eraser: --anchor vase "
                 "--anchor-within 0.18)")] = None,
        tcp_obs: Annotated[str, typer.Option(
            help="the observed TCP poses: relative (to the last observation: where the arm "
                 "is must come from the images or the tracked objects' poses, which are in "
                 "the TCP frame), world, or auto (relative with cameras)")] = "auto",
        tokenizer_epochs: Annotated[int, typer.Option(help="stage 1 epochs")] = 100,
        diffusion_epochs: Annotated[int, typer.Option(help="stage 2 epochs")] = 200,
        batch_size: Annotated[int, typer.Option(help="windows per batch")] = 64,
        horizon: Annotated[int, typer.Option(help="action chunk, steps")] = 32,
        latent_dim: Annotated[int, typer.Option(help="latent action dimension")] = 8,
        downsample: Annotated[int, typer.Option(
            help="action steps per latent step (a power of two): with --latent-dim, how much "
                 "of the chunk the latent can carry; the rest the decoder takes from the "
                 "feedback (tactar bench feedback)")] = 4,
        unet_dims: Annotated[str, typer.Option(
            help="slow policy U-Net widths, e.g. 512,1024,2048 on a GPU")] = "64,128",
        val_episodes: Annotated[int, typer.Option(help="episodes held out")] = 1,
        tokenizer_candidates: Annotated[int, typer.Option(
            help="train this many tokenizers in stage 1 and keep one whose decoder presses on "
                 "when contact is lost, the most accurate of those (the probe of tactar bench "
                 "feedback on the dataset's in-contact windows)")] = 1,
        seed: Annotated[int, typer.Option(help="seed")] = 0,
        device: Annotated[str, typer.Option(help="torch device")] = "cpu",
        resume_every_s: Annotated[float, typer.Option(
            help="save the run's state this often; run the same command again to resume")
        ] = 60.0,
        init: Annotated[Path | None, typer.Option(
            "--init", help="fine-tune this trained policy (RUN) instead of starting afresh, "
            "e.g. on `tactar export --interventions-only` data")] = None,
        select_rollouts: SelectRolloutsOpt = 0,
        select_every: SelectEveryOpt = 25,
        select_seed: Annotated[int, typer.Option(
            help="first seed of the check episodes (apart from the demonstrations' and tactar "
                 "eval's)")] = 500,
        select_variation: Annotated[str, typer.Option(
            help="perturbation of the check episodes")] = "none",
        select_task: Annotated[str | None, typer.Option(
            help="simulated task of the checks [default: the dataset's]")] = None,
        as_json: JsonOpt = False,
    ) -> None:
        """Train a Reactive Diffusion Policy (tokenizer, then latent diffusion) on a zarr export,
        or with --policy dp the Diffusion Policy baseline (actions sampled directly).

        Writes RUN/policy.pt, RUN/training.json (figures) and RUN/training.png (curves).
        """
        from tactar.errors import ConfigError
        from tactar.policy import (
            TCP_OBS,
            ModelConfig,
            RolloutSelection,
            TrainConfig,
            WindowSpec,
            train_rdp,
        )

        if trajectory not in ("relative", "absolute"):
            raise ConfigError(f"unknown trajectory {trajectory!r}; use relative or absolute")
        if tcp_obs not in TCP_OBS:
            raise ConfigError(f"unknown --tcp-obs {tcp_obs!r}; use {', '.join(TCP_OBS)}")
        relative_obs = TCP_OBS[tcp_obs]
        cfg = TrainConfig(
            dataset=dataset, out_dir=out or _default_run_dir(), feedback=feedback,
            cameras=cameras, objects=objects,
            window=WindowSpec(horizon=horizon, relative=trajectory == "relative",
                              relative_obs=relative_obs, anchor=anchor,
                              anchor_within=anchor_within),
            model=ModelConfig(latent_dim=latent_dim, downsample=downsample,
                              down_dims=_dims(unet_dims), policy=policy, tokenizer=tokenizer),
            tokenizer_epochs=tokenizer_epochs,
            diffusion_epochs=diffusion_epochs, batch_size=batch_size, val_episodes=val_episodes,
            tokenizer_candidates=tokenizer_candidates, seed=seed, device=device,
            resume_every_s=resume_every_s, init=init,
            selection=RolloutSelection(episodes=select_rollouts, every_epochs=select_every,
                                       seed=select_seed, variation=select_variation,
                                       task=select_task),
        )
        r = train_rdp(cfg)
        if os.environ.get("RANK", "0") != "0":
            return  # one of several torchrun processes: the first one reports
        val = ""
        if r.val_position_error_mm is not None:
            val = (f"; held out: tokenizer L1 {r.val_tokenizer_l1:.4f}, "
                   f"TCP position error {r.val_position_error_mm:.2f} mm")
        for c in r.tokenizer_selection:
            typer.echo(f"tokenizer candidate {c['candidate']}: lost contact "
                       f"{c['lost_contact_mm']:+.1f} mm (> 0 retracts), L1 {c['l1']:.4f} "
                       f"({c['l1_on']}){'  <- chosen' if c.get('chosen') else ''}")
        for c in r.rollout_checks:
            typer.echo(f"rollout check, epoch {c['epoch']}: score {c['mean_score']:.2f} "
                       f"{c['scores']}{'  <- kept' if c['epoch'] == r.selected_epoch else ''}")
        typer.echo(
            f"{r.checkpoint}: {r.episodes} episodes, {r.windows} windows, "
            f"{r.tokenizer_steps}+{r.diffusion_steps} steps in {r.seconds:.1f} s; "
            f"tokenizer L1 {r.tokenizer_l1:.4f}, diffusion loss {r.diffusion_loss:.4f}{val}"
        )
        if as_json:
            d = r.to_dict()
            d.pop("curves")
            typer.echo(json.dumps(d))

    @app.command("eval")
    def eval_(
        checkpoint: Annotated[Path, typer.Argument(help="policy.pt or its run folder")],
        task: Annotated[str | None, typer.Option(
            help="wipe, peel or lift [default: the training data's]")] = None,
        episodes: Annotated[int, typer.Option(help="number of episodes")] = 3,
        seed: Annotated[int, typer.Option(help="seed of the first episode")] = 1000,
        variation: Annotated[str, typer.Option(
            help="none, before-contact, after-contact")] = "none",
        seconds: Annotated[float | None, typer.Option(help="simulated seconds per episode")] = None,
        execute_steps: Annotated[int | None, typer.Option(
            help="actions of each chunk executed before re-planning [default: 3/4 of it]")] = None,
        latency_steps: Annotated[int, typer.Option(
            help="latency matching: first actions of a chunk skipped")] = 0,
        crossfade_steps: Annotated[int, typer.Option(
            help="steps over which a new chunk takes over from the rest of the last one "
                 "(0: at once; at most chunk - execute steps)")] = 0,
        rebase_steps: Annotated[int | None, typer.Option(
            help="a new chunk starts at the position last commanded, the offset fading out "
                 "over this many steps (0: none) [default: the executed steps for a policy "
                 "anchored at an object, else 0]")] = None,
        max_force: Annotated[float | None, typer.Option(
            help="safety stop above this TCP contact force, N (0: none)")] = 60.0,
        record: Annotated[Path | None, typer.Option(
            "--record", help="also record each rollout (MCAP) into this folder")] = None,
        device: Annotated[str, typer.Option(help="torch device")] = "cpu",
        as_json: JsonOpt = False,
    ) -> None:
        """Run a trained policy in the simulator and score it with the task."""
        from tactar.policy import EvalConfig, RunnerConfig, evaluate_in_sim

        r = evaluate_in_sim(EvalConfig(
            checkpoint=checkpoint, task=task, episodes=episodes, seed=seed, variation=variation,
            seconds=seconds, device=device, record_dir=record,
            runner=RunnerConfig(execute_steps=execute_steps, latency_steps=latency_steps,
                                crossfade_steps=crossfade_steps, rebase_steps=rebase_steps,
                                max_contact_force_n=max_force or None),
        ))
        for e in r.episodes:
            typer.echo(
                f"  seed {e.seed}: score {e.score:.3f}, max force {e.max_contact_force_n:.1f} N, "
                f"TCP travel {e.tcp_travel_m:.3f} m, {e.plans} plans, "
                f"{e.rejected_targets} targets rejected"
                + (f", stopped ({e.stopped})" if e.stopped else "")
                + (f" -> {e.recording}" if e.recording else "")
            )
        typer.echo(
            f"{r.task} ({r.variation}): mean score {r.mean_score:.3f} over {len(r.episodes)} "
            f"episodes; slow policy {r.plan_ms_p50:.1f} / {r.plan_ms_p99:.1f} ms, fast policy "
            f"{r.act_ms_p50:.2f} / {r.act_ms_p99:.2f} ms per call (p50 / p99)"
        )
        if as_json:
            typer.echo(json.dumps(r.to_dict()))
