"""``tactar track``, ``tactar pca fit``, ``tactar sensors``: thin wrappers over tactar.tactile."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from tactar.errors import InputError

SensorOpt = Annotated[
    str, typer.Option("--sensor", "-s", help="profile name (tactar sensors list) or .toml path")
]
GridOpt = Annotated[
    str,
    typer.Option(help="'profile': frame 0 must show the profile's grid; 'auto': any markers"),
]


def register(app: typer.Typer) -> None:
    app.command("track")(track)
    pca_app = typer.Typer(help="Fit and inspect the tactile PCA embedding.", no_args_is_help=True)
    pca_app.command("fit")(pca_fit)
    app.add_typer(pca_app, name="pca")
    sensors_app = typer.Typer(help="Sensor profiles.", no_args_is_help=True)
    sensors_app.command("list")(sensors_list)
    app.add_typer(sensors_app, name="sensors")


def track(
    input_path: Annotated[Path, typer.Argument(metavar="INPUT", help="video file or image folder")],
    sensor: SensorOpt = "gelsight-mini",
    out: Annotated[Path, typer.Option(help="flow.npz to write")] = Path("flow.npz"),
    video: Annotated[Path | None, typer.Option(help="write an overlay video (mp4)")] = None,
    grid: GridOpt = "profile",
    reset_at: Annotated[
        list[int] | None, typer.Option(help="re-zero the reference at these frame indices")
    ] = None,
) -> None:
    """Track the markers of INPUT (frame 0 = unloaded gel) and write flow.npz."""
    from tactar.tactile import TrackerConfig, load_profile
    from tactar.tactile.offline import track_input

    if grid not in ("profile", "auto"):
        raise InputError(f"--grid must be 'profile' or 'auto', not {grid!r}")
    profile = load_profile(sensor)
    if profile.kind != "optical":
        raise InputError(f"sensor {profile.name} is a {profile.kind} sensor; track needs markers")
    config = TrackerConfig(grid=grid, auto_rezero_s=None)  # type: ignore[arg-type]
    result = track_input(
        input_path,
        profile,
        config=config,
        reset_at=reset_at or (),
        video_out=video,
        show_progress=True,
    )
    result.save(out)
    peak = float(np.linalg.norm(result.flow, axis=-1).max())
    missing = int((~result.valid[result.frame_valid]).sum())
    fps = result.frames / max(result.seconds, 1e-9)
    typer.echo(
        f"{input_path}: {result.frames} frames, {result.reference.shape[0]} markers, "
        f"{int((~result.frame_valid).sum())} invalid frames, {missing} missing marker-frames, "
        f"max flow {peak:.1f} px, tracking {fps:.0f} frames/s -> {out}"
    )


def pca_fit(
    inputs: Annotated[
        list[Path] | None,
        typer.Argument(
            metavar="INPUTS", help="flow.npz files, videos, image folders, recordings (.mcap)"
        ),
    ] = None,
    sensor: SensorOpt = "gelsight-mini",
    d: Annotated[int, typer.Option("-d", help="number of components")] = 15,
    out: Annotated[Path | None, typer.Option(help="output .npz")] = None,
    plot: Annotated[Path | None, typer.Option(help="reconstruction plot (PNG)")] = None,
    synthetic: Annotated[
        int, typer.Option(help="add N simulated random-poke sequences (the shipped default)")
    ] = 0,
    seed: int = 0,
) -> None:
    """Fit the tactile PCA embedding on marker flow."""
    from tactar.record import episode_marker_flows
    from tactar.tactile import load_profile
    from tactar.tactile.pca import fit_pca, plot_reconstruction
    from tactar.tactile.training_data import collect_flows

    profile = load_profile(sensor)
    flows = collect_flows(profile, inputs or [], synthetic_sequences=synthetic, seed=seed,
                          recordings=episode_marker_flows)
    pca = fit_pca(flows, n_components=d, sensor=profile.name)
    out = out or Path("calibration/pca") / f"{profile.name}.npz"
    pca.save(out)
    plot = plot or out.with_suffix(".png")
    plot_reconstruction(pca, plot)
    rmse = pca.reconstruction_rmse_px
    shown = ", ".join(f"{k}:{rmse[k]:.3f}" for k in (1, 2, 4, 8, d) if k < rmse.shape[0])
    typer.echo(
        f"fitted {d} components on {flows.shape[0]} frames x {flows.shape[1]} markers; "
        f"RMS reconstruction error per marker [px] by components {shown} -> {out} (plot {plot})"
    )


def sensors_list() -> None:
    """List the sensor profiles (built-in and user)."""
    from tactar.tactile import available_profiles, load_profile

    for name, path in available_profiles().items():
        p = load_profile(path)
        grid = f"{p.markers.rows}x{p.markers.cols}" if p.markers else "-"
        typer.echo(f"{name:16s} {p.kind:8s} {p.fps:5.0f} fps  grid {grid:6s} {path}")
