"""``tactar bench ...``: run a benchmark and print its figures."""

from __future__ import annotations

import json
from typing import Annotated

import typer

JsonOpt = Annotated[bool, typer.Option("--json", help="also print the figures as one JSON line")]


def _emit(results: dict[str, object], as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(results, default=float))


def register(app: typer.Typer) -> None:
    bench = typer.Typer(help="Benchmarks: figures and ratios to the targets.", no_args_is_help=True)

    @bench.command("tactile")
    def tactile(
        frames: Annotated[int, typer.Option(help="frames per timing run")] = 400,
        as_json: JsonOpt = False,
    ) -> None:
        """Marker detection + tracking: speed, flow error, swaps (one core)."""
        from tactar.bench.tactile import run_tactile_benchmark

        _emit(run_tactile_benchmark(frames=frames), as_json)

    app.add_typer(bench, name="bench")
