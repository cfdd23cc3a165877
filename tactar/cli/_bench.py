"""``tactar bench ...``: parse the options, run a benchmark and print its result."""

from __future__ import annotations

from typing import Annotated

import typer

from tactar.cli._policy import SelectEveryOpt, SelectRolloutsOpt

JsonOpt = Annotated[
    bool, typer.Option("--json", help="also print the raw numbers and figures as one JSON line")
]


def register(app: typer.Typer) -> None:
    bench = typer.Typer(help="Benchmarks: figures and ratios to the targets.", no_args_is_help=True)

    @bench.command("tactile")
    def tactile(
        frames: Annotated[int, typer.Option(help="frames per timing run")] = 400,
        as_json: JsonOpt = False,
    ) -> None:
        """Marker detection + tracking: speed, flow error, swaps (one core)."""
        from tactar.bench import print_result
        from tactar.bench.tactile import run

        print_result(run(frames=frames), as_json=as_json)

    @bench.command("sim")
    def sim(
        seconds: Annotated[float, typer.Option(help="simulated seconds per run")] = 8.0,
        all_variations: Annotated[bool, typer.Option(help="also score perturbed runs")] = False,
        as_json: JsonOpt = False,
    ) -> None:
        """Simulator: real-time factor with/without rendering, tactile synthesis, expert scores."""
        from tactar.bench import print_result
        from tactar.bench.sim import run

        print_result(run(seconds=seconds, all_variations=all_variations), as_json=as_json)

    @bench.command("server")
    def server(
        duration_s: Annotated[float, typer.Option(help="measured seconds")] = 8.0,
        viewers: Annotated[int, typer.Option(help="watching clients")] = 10,
        as_json: JsonOpt = False,
    ) -> None:
        """Server on loopback: sensor-to-client latency and load with many viewers."""
        from tactar.bench import print_result
        from tactar.bench.server import run

        print_result(run(duration_s=duration_s, viewers=viewers), as_json=as_json)

    @bench.command("live")
    def live(
        task: Annotated[str, typer.Option(help="simulated task (lift: two arms)")] = "wipe",
        seconds: Annotated[float, typer.Option(help="measured seconds")] = 60.0,
        watchers: Annotated[int, typer.Option(help="watching clients (one never reads)")] = 20,
        flood_s: Annotated[float, typer.Option(help="seconds of 10 kHz ping flood after")] = 10.0,
        config: Annotated[
            str | None, typer.Option(help="serve settings (TOML) for the server under test")
        ] = None,
        as_json: JsonOpt = False,
    ) -> None:
        """`tactar serve` (default rig) under a controller, many watchers and a hostile one."""
        from tactar.bench import print_result
        from tactar.bench.live import LiveLoad, run

        load = LiveLoad(task=task, seconds=seconds, watchers=watchers, flood_s=flood_s,
                        config=config)
        print_result(run(load), as_json=as_json)

    @bench.command("live-policy")
    def live_policy(
        policy: Annotated[str, typer.Option("--policy", help="a trained policy (RUN folder)")],
        task: Annotated[
            str | None, typer.Option(help="simulated task (default: the policy's)")
        ] = None,
        seconds: Annotated[float, typer.Option(help="measured seconds")] = 20.0,
        max_force: Annotated[float, typer.Option(
            help="safety stop above this TCP contact force, N (0: none), as serve's "
            "policy_max_force_n; a stop ends the measurement early")] = 60.0,
        as_json: JsonOpt = False,
    ) -> None:
        """`tactar serve --policy RUN`: the fast loop's jitter while the slow policy plans."""
        from pathlib import Path

        from tactar.bench import print_result
        from tactar.bench.live_policy import run

        print_result(run(Path(policy), task=task, seconds=seconds, max_force_n=max_force or None),
                     as_json=as_json)

    @bench.command("feedback")
    def feedback(
        policy: Annotated[str, typer.Option("--policy", help="a trained RDP (RUN folder)")],
        data: Annotated[str, typer.Option(
            "--data", help="a zarr export with the policy's keys (its demonstrations)")],
        contact: Annotated[float, typer.Option(
            help="force that counts as contact (N)")] = 3.0,
        plot: Annotated[str | None, typer.Option(help="also plot the response (PNG)")] = None,
        as_json: JsonOpt = False,
    ) -> None:
        """Which way the fast policy moves the arm when its contact is lost (offline)."""
        from pathlib import Path

        from tactar.bench import print_result
        from tactar.bench.feedback import run

        print_result(run(Path(policy), Path(data), contact_n=contact,
                         plot=Path(plot) if plot else None), as_json=as_json)

    @bench.command("learning")
    def learning(
        tasks: Annotated[str, typer.Option(help="comma-separated sim tasks")] = "peel,wipe",
        out: Annotated[str, typer.Option(help="results folder (reused when re-run)")] = "results",
        demos: Annotated[int, typer.Option(help="scripted demonstrations per task")] = 20,
        demo_variations: Annotated[str, typer.Option(
            help="the perturbations the demonstrations are recorded under, in turn "
                 "(e.g. none,after-contact: every second one has the object moving in "
                 "contact)")] = "none",
        push: Annotated[float, typer.Option(
            help="DART-style pushes of the expert's targets, up to this many m")] = 0.008,
        push_in_contact: Annotated[str, typer.Option(
            help="any; across: no push along the pressing tool's axis; along: in contact, "
                 "pushes only along it")] = "any",
        push_lift: Annotated[float, typer.Option(
            help="with --push-in-contact along: one lift off the pressed surface per "
                 "demonstration, by up to this many m (tactar record --push-lift)")] = 0.0,
        placement: Annotated[str, typer.Option(
            help="random: each demonstration's objects placed from its seed; stratified: "
                 "the demonstrations cover the placement ranges evenly (tactar record "
                 "--placement)")] = "random",
        seeds: Annotated[int, typer.Option(help="evaluation seeds per table cell")] = 10,
        variants: Annotated[str, typer.Option(
            help="of rdp,dp,rdp-symmetric,rdp-force,rdp-absolute,rdp-small-latent,"
                 "rdp-small-latent-symmetric (docs/policy.md)")
        ] = "rdp,dp,rdp-symmetric,rdp-force,rdp-absolute,rdp-small-latent",
        variations: Annotated[str, typer.Option(
            help="none,before-contact,after-contact")] = "none,before-contact,after-contact",
        tokenizer_epochs: Annotated[int, typer.Option(help="stage 1 epochs")] = 100,
        diffusion_epochs: Annotated[int, typer.Option(help="stage 2 epochs")] = 200,
        unet_dims: Annotated[str, typer.Option(help="U-Net widths")] = "64,128",
        cameras: Annotated[bool, typer.Option("--cameras/--no-cameras")] = False,
        tcp_obs: Annotated[str, typer.Option(
            help="every training's observed TCP poses (tactar train --tcp-obs): relative, "
                 "world or auto")] = "auto",
        anchors: Annotated[str, typer.Option(
            "--anchors", help="task=object pairs: relative actions anchored at a tracked "
            "object instead of the TCP; task=object@m: only within m metres of it, e.g. "
            "wipe=vase@0.18 ('' for none)")] = "",
        train_seed: Annotated[int, typer.Option(
            help="seeds the trainings (another seed: the spread between trainings)")] = 0,
        tokenizer_candidates: Annotated[int, typer.Option(
            help="tokenizers trained per RDP variant the feedback probe can read; the one "
                 "kept presses on when contact is lost (tactar train --tokenizer-candidates)")
        ] = 1,
        select_rollouts: SelectRolloutsOpt = 0,
        select_every: SelectEveryOpt = 25,
        device: Annotated[str, typer.Option(help="torch device")] = "cpu",
        as_json: JsonOpt = False,
    ) -> None:
        """The paper's comparison in the simulator: RDP vs DP and the ablations, per task
        and variation (tables as markdown + JSON + a plot)."""
        from pathlib import Path

        from tactar.bench import print_result
        from tactar.bench.learning import LearningLoad, parse_anchor, run
        from tactar.errors import ConfigError

        def split(text: str) -> tuple[str, ...]:
            return tuple(x.strip() for x in text.split(",") if x.strip())

        pairs = [p.partition("=") for p in split(anchors)]
        if any(not t or not o for t, _, o in pairs):
            raise ConfigError(f"--anchors must look like wipe=vase,lift=cup, got {anchors!r}")
        for _, _, o in pairs:
            parse_anchor(o)

        load = LearningLoad(
            tasks=split(tasks), out=Path(out), demos=demos, push_m=push, seeds=seeds,
            demo_variations=split(demo_variations),
            push_in_contact=push_in_contact, push_lift_m=push_lift, placement=placement,
            variants=split(variants), variations=split(variations),
            tokenizer_epochs=tokenizer_epochs, diffusion_epochs=diffusion_epochs,
            unet_dims=tuple(int(x) for x in split(unet_dims)), cameras=cameras, tcp_obs=tcp_obs,
            anchors={t.strip(): o.strip() for t, _, o in pairs}, train_seed=train_seed,
            tokenizer_candidates=tokenizer_candidates, select_rollouts=select_rollouts,
            select_every=select_every, device=device)
        print_result(run(load), as_json=as_json)

    @bench.command("web")
    def web(
        duration_s: Annotated[float, typer.Option(help="measured seconds per run")] = 5.0,
        as_json: JsonOpt = False,
    ) -> None:
        """WebXR page in headless Chromium: per-frame JS work, heap growth, uplink rate."""
        from tactar.bench import print_result
        from tactar.bench.web import run

        print_result(run(duration_s=duration_s), as_json=as_json)

    @bench.command("record")
    def record(
        duration_s: Annotated[float, typer.Option(help="recording seconds")] = 10.0,
        export_seconds: Annotated[float, typer.Option(help="episode length to export")] = 30.0,
        as_json: JsonOpt = False,
    ) -> None:
        """Recorder drops and writer CPU; zarr export speed."""
        from tactar.bench import print_result
        from tactar.bench.record import run

        print_result(run(duration_s=duration_s, export_seconds=export_seconds), as_json=as_json)

    @bench.command("policy")
    def policy(
        device: Annotated[str, typer.Option(help="torch device")] = "cpu",
        as_json: JsonOpt = False,
    ) -> None:
        """RDP: slow and fast policy inference time, training steps per second."""
        from tactar.bench import print_result
        from tactar.bench.policy import run

        print_result(run(device=device), as_json=as_json)

    app.add_typer(bench, name="bench")
