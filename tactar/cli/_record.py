"""``tactar record``, ``tactar recordings list|show|repair``, ``tactar export``,
``tactar preview``: parse and delegate to :mod:`tactar.record`, :mod:`tactar.export`,
:mod:`tactar.preview`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from tactar.errors import ConfigError

JsonOpt = Annotated[bool, typer.Option("--json", help="print the result as one JSON line")]


def _size(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000  # type: ignore[assignment]
    return str(n)


def _image_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(
            f"--image-size must look like 240x320 (height x width), got {text!r}"
        ) from None
    return h, w


def _record_through_server(task: str, episodes: int, out: Path, seed: int, variation: str,
                           seconds: float | None, cameras: bool, as_json: bool) -> None:
    from tactar.server import OperatorConfig, record_through_server
    from tactar.sim.tasks import TASKS, VARIATIONS

    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; use one of {', '.join(TASKS)}")
    if variation not in VARIATIONS:
        raise ConfigError(f"unknown variation {variation!r}; use one of {', '.join(VARIATIONS)}")
    results: list[tuple[Path, float]] = []

    def done(path: Path, score: float) -> None:
        results.append((path, score))
        if not as_json:
            typer.echo(f"{path}  teleoperated through the server  score {score:.2f}")

    record_through_server(OperatorConfig(task=task, episodes=episodes, out_dir=out, seed=seed,
                                         variation=variation, seconds=seconds,
                                         cameras=cameras), on_episode=done)
    if as_json:
        typer.echo(json.dumps([{"path": str(p), "score": s, "source": "teleop"}
                               for p, s in results]))


def register(app: typer.Typer) -> None:
    recordings = typer.Typer(help="Recorded episodes: list, inspect, repair.", no_args_is_help=True)

    @app.command("record")
    def record(
        sim: Annotated[
            bool, typer.Option("--sim", help="record in the simulator (headless)")
        ] = False,
        task: Annotated[str, typer.Option(help="wipe, peel or lift")] = "wipe",
        scripted: Annotated[bool, typer.Option("--scripted/--hold", help="scripted expert")] = True,
        episodes: Annotated[int, typer.Option(help="number of episodes")] = 1,
        out: Annotated[Path, typer.Option("--out", help="folder of the episode files")] = Path(
            "recordings"
        ),
        seconds: Annotated[float | None, typer.Option(help="simulated seconds per episode")] = None,
        seed: Annotated[int, typer.Option(help="seed of the first episode")] = 0,
        variation: Annotated[
            str, typer.Option(help="none, before-contact, after-contact")
        ] = "none",
        cameras: Annotated[bool, typer.Option("--cameras/--no-cameras")] = True,
        tactile_images: Annotated[
            bool, typer.Option("--tactile-images/--no-tactile-images")
        ] = True,
        through_server: Annotated[
            bool, typer.Option(
                "--through-server",
                help="teleoperate: the scripted expert drives a real `tactar serve` over its "
                     "WebSocket as a person would (controller poses, clutch, safety filter, "
                     "the server's recorder); real-time episodes with source: teleop")
        ] = False,
        push: Annotated[float, typer.Option(
            help="push the expert's targets by up to this many m now and then; the recorded "
                 "commands are the expert's corrections (DART-style demonstrations)")] = 0.0,
        push_in_contact: Annotated[str, typer.Option(
            help="any; across: while the tool presses on something, no push along its "
                 "axis (into or off the surface); along: in contact, pushes only along it"),
        ] = "any",
        push_lift: Annotated[float, typer.Option(
            help="with --push-in-contact along: once per episode, soon after the first "
                 "touch, lift the arm off along the tool by 0.5-1 times this many m (the "
                 "expert finding the surface again from well clear of it)")] = 0.0,
        placement: Annotated[str, typer.Option(
            help="random: each episode's objects placed from its seed; stratified: the "
                 "episodes cover the task's placement ranges evenly (a Latin hypercube: one "
                 "episode in each 1/N of every range)")] = "random",
        as_json: JsonOpt = False,
    ) -> None:
        """Record scripted demonstrations in the simulator (headless).

        Live episodes are recorded by `tactar serve` (controller A/B, the page or the API).
        """
        if not sim:
            raise ConfigError(
                "live recording runs inside `tactar serve` (A starts/stops, B discards); "
                "use `tactar record --sim --task wipe --scripted` for simulated demonstrations"
            )
        from tactar.sim.tasks import placement_design

        placements = placement_design(task, max(episodes, 1), placement, seed)
        if through_server:
            if placements is not None:
                raise ConfigError("--placement stratified places the simulated objects itself; "
                                  "--through-server's task places them from --seed")
            if not scripted:
                raise ConfigError("--through-server needs the scripted expert (--scripted)")
            if push:
                raise ConfigError("--push pushes the simulated expert's own targets; "
                                  "--through-server records what the server's clutch sends")
            _record_through_server(task, episodes, out, seed, variation, seconds, cameras,
                                   as_json)
            return
        from tactar.record import SimRecordConfig, record_sim_episodes

        def done(info) -> None:
            if not as_json:
                typer.echo(
                    f"{info.path}  {info.duration_s:.1f} s  {info.label}  "
                    f"{_size(info.bytes)}  dropped {info.dropped_total}"
                )

        infos = record_sim_episodes(
            SimRecordConfig(
                task=task,
                episodes=episodes,
                out_dir=out,
                scripted=scripted,
                seconds=seconds,
                seed=seed,
                variation=variation,
                cameras=cameras,
                tactile_images=tactile_images,
                push_m=push,
                push_in_contact=push_in_contact,
                push_lift_m=push_lift,
                placements=placements,
            ),
            on_episode=done,
        )
        if as_json:
            typer.echo(
                json.dumps(
                    [
                        {
                            "path": str(i.path),
                            "duration_s": i.duration_s,
                            "label": i.label,
                            "dropped": i.dropped_total,
                        }
                        for i in infos
                    ]
                )
            )

    @recordings.command("list")
    def list_cmd(
        folder: Annotated[Path, typer.Argument(help="folder of episodes")] = Path("recordings"),
        as_json: JsonOpt = False,
    ) -> None:
        """Table of episodes: episode, duration, task, sensors, label, size."""
        from tactar.record import list_recordings

        rows = list_recordings(folder)
        if as_json:
            typer.echo(json.dumps([{**r.__dict__, "path": str(r.path)} for r in rows]))
            return
        if not rows:
            typer.echo(f"no episodes in {folder}")
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=str(folder))
        for col in ("episode", "duration", "task", "sensors", "label", "size", "state"):
            table.add_column(col, justify="right" if col in ("duration", "size") else "left")
        for r in rows:
            dur = "?" if r.duration_s is None else f"{r.duration_s:.1f} s"
            state = r.state if r.state != "unfinished" else "unfinished: run `recordings repair`"
            table.add_row(
                r.episode,
                dur,
                r.task,
                ", ".join(r.sensors),
                r.label,
                _size(r.size_bytes),
                state if not r.error else r.error,
            )
        Console(width=160).print(table)

    @recordings.command("show")
    def show(
        file: Annotated[Path, typer.Argument(help="an episode .mcap")],
        plot: Annotated[Path | None, typer.Option(
            help="PNG of the force stability plot [default: beside FILE]")] = None,
        no_plot: Annotated[bool, typer.Option("--no-plot", help="skip the plot")] = False,
        arm: Annotated[str | None, typer.Option(help="arm for the force analysis")] = None,
        window: Annotated[int, typer.Option(help="rolling window, steps")] = 10,
        rate: Annotated[float, typer.Option(help="step rate for the force analysis, Hz")] = 24.0,
        as_json: JsonOpt = False,
    ) -> None:
        """Metadata, streams and the force-stability figure (rolling std, 10 steps).

        The paper's data-quality measure: the rolling standard deviation of the contact
        force over a window of 10 steps, printed and plotted to a PNG.
        """
        from tactar.record import force_stability, load_episode, plot_force_stability, topic_counts

        ep = load_episode(file, images=False)
        stab = force_stability(ep, arm, rate_hz=rate, window=window)
        out_png = None
        if not no_plot:
            out_png = plot or file.with_name(  # beside the episode, not in the cwd
                f"{file.name.removesuffix('.part').removesuffix('.mcap')}_force_std.png"
            )
            plot_force_stability(stab, out_png, title=f"{file.name} ({ep.task}, {ep.label})")
        facts = {
            "file": str(file),
            "task": ep.task,
            "label": ep.label,
            "complete": ep.complete,
            "repaired": ep.repaired,
            "duration_s": round(ep.duration_s, 3),
            "score": (ep.end or {}).get("score"),
            "dropped": (ep.end or {}).get("dropped", {}),
            "sensors": ep.sensors,
            "cameras": sorted(ep.cameras),
            "arms": sorted(ep.arms),
            "streams": topic_counts(file) or ep.counts,
            "software": ep.metadata.get("software"),
            "force_rolling_std": {
                "arm": stab.arm,
                "window_steps": window,
                "rate_hz": rate,
                "mean_n": round(stab.mean_std_n, 4),
                "p95_n": round(stab.p95_std_n, 4),
                "max_n": round(stab.max_std_n, 4),
                "contact_fraction": round(stab.contact_fraction, 3),
            },
            "plot": str(out_png) if out_png else None,
        }
        if as_json:
            typer.echo(json.dumps(facts, default=str))
            return
        typer.echo(
            f"{file}: task {ep.task}, label {ep.label}, {ep.duration_s:.2f} s"
            + ("" if ep.complete else f"  (unfinished, salvaged: {ep.salvage_error})")
            + ("  (repaired)" if ep.repaired else "")
        )
        for key in ("started_utc", "clock", "notes", "operator", "source", "seed"):
            if key in ep.metadata:
                typer.echo(f"  {key}: {ep.metadata[key]}")
        typer.echo(f"  software: {ep.metadata.get('software')}")
        if ep.end:
            typer.echo(f"  score: {ep.end.get('score', '-')}  dropped: {ep.end.get('dropped', {})}")
        span = max(ep.duration_s, 1e-9)
        typer.echo("  streams:")
        for topic, n in sorted((topic_counts(file) or ep.counts).items()):
            typer.echo(f"    {topic:40s} {n:7d}  {n / span:7.1f} Hz")
        typer.echo(
            f"  contact force rolling std ({window} steps at {rate:g} Hz, arm {stab.arm}): "
            f"mean {stab.mean_std_n:.3f} N, p95 {stab.p95_std_n:.3f} N, "
            f"max {stab.max_std_n:.3f} N, "
            f"in contact {100 * stab.contact_fraction:.0f} % of steps"
        )
        if out_png:
            typer.echo(f"  plot: {out_png}")

    @recordings.command("repair")
    def repair(
        file: Annotated[Path, typer.Argument(help="a cut-short episode (.mcap.part or .mcap)")],
        out: Annotated[Path | None, typer.Option(help="output (default: NAME.mcap)")] = None,
        force: Annotated[bool, typer.Option("--force", help="replace an existing output")] = False,
        remove_source: Annotated[
            bool, typer.Option("--remove-source", help="delete the source after a verified repair")
        ] = False,
    ) -> None:
        """Salvage every complete chunk into a valid, finalised MCAP."""
        from tactar.record import repair_recording

        r = repair_recording(file, out, overwrite=force, remove_source=remove_source)
        lost = ""
        if r.stopped_because:
            lost = f"; lost: {r.stopped_because}"
        typer.echo(
            f"{r.output}: {r.messages} messages salvaged{lost}"
            + (" (the source had a summary: damaged parts were skipped, the rest kept)"
               if r.already_complete and r.stopped_because else
               " (the source was already complete)" if r.already_complete else "")
        )

    @recordings.command("label")
    def label_cmd(
        file: Annotated[Path, typer.Argument(help="a finished episode .mcap")],
        label: Annotated[str, typer.Argument(help="success, failure or unknown")],
        score: Annotated[float | None, typer.Option(help="task score 0..1")] = None,
        notes: Annotated[str | None, typer.Option(help="free text")] = None,
    ) -> None:
        """Set the success label of an episode after the fact (rewrites it atomically)."""
        from tactar.record import LABELS, relabel_recording

        if label not in LABELS:
            raise ConfigError(f"label must be one of {', '.join(LABELS)}, got {label!r}")
        relabel_recording(file, label, score=score, notes=notes)
        typer.echo(f"{file}: label {label}")

    @app.command("export")
    def export(
        folder: Annotated[Path, typer.Argument(help="folder of episodes (or one .mcap)")],
        out: Annotated[Path, typer.Option("--out", help="output dataset, e.g. data.zarr")],
        to: Annotated[str, typer.Option("--to", help="zarr (lerobot: not yet)")] = "zarr",
        rate: Annotated[float, typer.Option(help="timeline rate, Hz")] = 24.0,
        image_size: Annotated[str, typer.Option(help="camera images, HEIGHTxWIDTH")] = "240x320",
        align: Annotated[str, typer.Option(help="interp or nearest")] = "interp",
        episodes: Annotated[str | None, typer.Option(help='selection, e.g. "0-9,12"')] = None,
        label: Annotated[
            list[str] | None, typer.Option(help="only these labels (repeatable)")
        ] = None,
        overwrite: Annotated[
            bool, typer.Option("--overwrite", help="replace --out when done")
        ] = False,
        skip_bad: Annotated[
            bool, typer.Option("--skip-bad", help="skip unreadable/incomplete episodes")
        ] = False,
        progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
        interventions_only: Annotated[
            bool, typer.Option("--interventions-only", help="only the operator's takeovers of "
                               "a policy (tactar serve --policy), each with --context before it")
        ] = False,
        context: Annotated[float, typer.Option(help="seconds kept before each intervention")] = 1.0,
        as_json: JsonOpt = False,
    ) -> None:
        """Export episodes to the diffusion_policy ReplayBuffer layout (zarr format 2)."""
        if to != "zarr":
            raise ConfigError(f"--to {to!r} is not supported yet; use --to zarr")
        from tactar.export import ExportConfig, export_zarr

        report = export_zarr(
            folder,
            out,
            ExportConfig(
                rate_hz=rate,
                image_size_hw=_image_size(image_size),
                align=align,  # type: ignore[arg-type]
                episodes=episodes,
                labels=tuple(label) if label else None,
                overwrite=overwrite,
                skip_bad=skip_bad,
                progress=progress,
                interventions_only=interventions_only,
                context_s=context,
            ),
        )
        if as_json:
            typer.echo(
                json.dumps(
                    {
                        "output": str(report.output),
                        "steps": report.total_steps,
                        "episodes": [e.__dict__ for e in report.episodes],
                        "skipped": [e.__dict__ for e in report.skipped],
                        "keys": report.keys,
                        "seconds": report.seconds,
                    },
                    default=str,
                )
            )
            return
        typer.echo(
            f"{report.output}: {len(report.episodes)} episodes, {report.total_steps} steps "
            f"at {rate:g} Hz, {report.recorded_s:.1f} s of data in {report.seconds:.1f} s"
        )
        for e in report.episodes:
            gaps = [
                f"{g['stream']} {g['gaps']} gap(s), max {g['max_gap_s'] * 1e3:.0f} ms"
                for g in e.gaps
                if g["gaps"]
            ]
            typer.echo(
                f"  {Path(e.source).name}: {e.steps} steps, {e.label}"
                + (f"; gaps: {'; '.join(gaps)}" if gaps else "; no gaps")
                + (f"; {e.note}" if e.note else "")
            )
        for e in report.skipped:
            typer.echo(f"  skipped {Path(e.source).name}: {e.note}")
        for key, (shape, dtype) in report.keys.items():
            typer.echo(f"  data/{key:36s} {shape!s:24s} {dtype}")

    @app.command("preview")
    def preview(
        file: Annotated[Path | None, typer.Argument(help="an episode .mcap to play back")] = None,
        server: Annotated[str, typer.Option(help="live server URL")] = "https://127.0.0.1:8443",
        token: Annotated[str | None, typer.Option(help="session token (recording buttons)")] = None,
        port: Annotated[int, typer.Option(help="viser port")] = 8080,
    ) -> None:
        """Desktop 3D view (viser): playback of an episode, or the live server."""
        from tactar.preview import play_episode, preview_live

        if file is not None:
            play_episode(file, port=port)
        else:
            preview_live(server, token=token, port=port)

    app.add_typer(recordings, name="recordings")
