"""``tactar serve``: the teleoperation server. Parses options and delegates."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from tactar.server import CertificatePaths


def serve_command(
    host: Annotated[
        str | None, typer.Option(help="interface to listen on (default 0.0.0.0)")
    ] = None,
    port: Annotated[int | None, typer.Option(help="TCP port (default 8443)")] = None,
    token: Annotated[
        str | None, typer.Option(help="session token (default: random, stored in the config dir)")
    ] = None,
    no_tls: Annotated[
        bool, typer.Option("--no-tls", help="plain HTTP, for localhost with adb reverse")
    ] = False,
    sim: Annotated[
        bool | None,
        typer.Option(
            "--sim/--no-sim",
            help="simulated arm and sensors (default: sim unless sensors are configured)",
        ),
    ] = None,
    bimanual: Annotated[bool, typer.Option(help="two simulated arms (left/right)")] = False,
    task: Annotated[str | None, typer.Option(help="simulated task (wipe, peel, lift)")] = None,
    seed: Annotated[
        int | None, typer.Option(help="seed of the simulated task (object placement)")
    ] = None,
    variation: Annotated[
        str | None, typer.Option(help="the task's perturbation: none, before-contact, "
                                      "after-contact")
    ] = None,
    policy: Annotated[
        Path | None, typer.Option("--policy", help="a trained policy (RUN folder from tactar "
                                  "train) drives the arms; squeeze a grip to take an arm over")
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="TOML file of serve settings")
    ] = None,
    record_dir: Annotated[
        Path | None, typer.Option(help="where episodes go (default: recordings/)")
    ] = None,
    no_record: Annotated[
        bool, typer.Option("--no-record", help="do not record episodes (A/B do nothing)")
    ] = False,
    no_qr: Annotated[bool, typer.Option("--no-qr", help="do not draw the QR code")] = False,
) -> None:
    """Start the teleoperation server and print the URL to open on the Quest 3."""
    from tactar.server import banner, load_settings, serve

    settings = load_settings(
        config,
        host=host,
        port=port,
        token=token,
        tls=False if no_tls else None,
        sim=sim,
        bimanual=bimanual or None,
        task=task,
        seed=seed,
        variation=variation,
        policy=policy,
        record_dir=record_dir,
        record=False if no_record else None,
    )
    robot = "simulated arm" if settings.use_sim else "configured sensors"
    if settings.policy is not None:
        robot += f", driven by the policy {settings.policy}"

    def on_ready(session_token: str, cert: CertificatePaths | None) -> None:
        typer.echo(banner(settings, session_token, cert, robot=robot, qr=not no_qr))

    serve(settings, on_ready=on_ready)


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_command)
