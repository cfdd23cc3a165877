"""``tactar sim ...``: run a simulated task headless, or open it in the MuJoCo viewer."""

from __future__ import annotations

import json
from typing import Annotated

import typer

TaskOpt = Annotated[str, typer.Option("--task", help="wipe, peel or lift")]
VariationOpt = Annotated[
    str, typer.Option("--variation", help="none, before-contact or after-contact")
]
ScriptedOpt = Annotated[
    bool, typer.Option("--scripted", help="drive the arms with the scripted expert")
]
SeedOpt = Annotated[int, typer.Option("--seed", help="seeds object pose and perturbations")]
CupOpt = Annotated[str, typer.Option("--cup", help="lift only: soft or hard paper cup")]


def register(app: typer.Typer) -> None:
    sim = typer.Typer(
        help="Simulator: tasks with scores, headless or in the viewer.", no_args_is_help=True
    )

    @sim.command("run")
    def run(
        task: TaskOpt = "wipe",
        variation: VariationOpt = "none",
        scripted: ScriptedOpt = False,
        seconds: Annotated[
            float | None, typer.Option("--seconds", help="simulated seconds (default: task's)")
        ] = None,
        seed: SeedOpt = 0,
        cup: CupOpt = "soft",
        render: Annotated[
            bool, typer.Option("--render/--no-render", help="render the cameras")
        ] = True,
        tactile: Annotated[
            bool, typer.Option("--tactile/--no-tactile", help="simulate the gel pads")
        ] = True,
        as_json: Annotated[
            bool, typer.Option("--json", help="print the summary as one JSON line, last")
        ] = False,
    ) -> None:
        """Run a task headless (scripted expert, or the arms holding still) and score it."""
        from tactar.sim import SimRunConfig, run_sim

        result = run_sim(
            SimRunConfig(
                task=task,
                variation=variation,
                scripted=scripted,
                seconds=seconds,
                seed=seed,
                cup=cup,
                cameras=render,
                tactile=tactile,
            )
        )
        if as_json:
            typer.echo(json.dumps(result.to_dict()))
            return
        typer.echo(
            f"{result.task} ({result.variation}, seed {result.seed}): score {result.score:.2f}  "
            f"{result.sim_seconds:.1f} s simulated at {result.real_time_factor:.2f}x real time, "
            f"max contact force {result.max_contact_force_n:.1f} N"
        )
        for name, n in {**result.tactile_frames, **result.camera_frames}.items():
            typer.echo(f"  {name}: {n} frames")

    @sim.command("view")
    def view(
        task: TaskOpt = "wipe",
        variation: VariationOpt = "none",
        scripted: Annotated[
            bool, typer.Option("--scripted/--hold", help="scripted expert, or arms holding still")
        ] = True,
        seed: SeedOpt = 0,
        cup: CupOpt = "soft",
    ) -> None:
        """Open the task in the MuJoCo viewer (needs a display)."""
        from tactar.sim import view_task

        view_task(task, variation=variation, scripted=scripted, seed=seed, cup=cup)

    app.add_typer(sim, name="sim")
