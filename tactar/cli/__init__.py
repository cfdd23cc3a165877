"""The ``tactar`` command. Each subsystem registers its own sub-commands; this module only
parses and delegates, and turns :class:`tactar.errors.TactarError` into one readable line
and exit code 2."""

from __future__ import annotations

import sys

import typer

from tactar.errors import TactarError

app = typer.Typer(
    name="tactar",
    help="Visual-tactile teleoperation (TactAR) and slow-fast policy learning (RDP).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _register() -> None:
    from tactar.cli import _bench, _tactile

    _tactile.register(app)
    _bench.register(app)
    for optional in ("_sim", "_serve", "_record", "_policy"):
        try:
            module = __import__(f"tactar.cli.{optional}", fromlist=["register"])
        except ModuleNotFoundError as exc:
            if exc.name != f"tactar.cli.{optional}":
                raise
            continue
        module.register(app)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``tactar`` script."""
    _register()
    try:
        app(args=argv, standalone_mode=True)
    except TactarError as exc:
        typer.secho(f"error: {exc}", err=True, fg=typer.colors.RED)
        sys.exit(2)
