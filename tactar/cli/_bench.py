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

    @bench.command("sim")
    def sim(
        seconds: Annotated[float, typer.Option(help="simulated seconds per run")] = 8.0,
        all_variations: Annotated[bool, typer.Option(help="also score perturbed runs")] = False,
        as_json: JsonOpt = False,
    ) -> None:
        """Simulator: real-time factor with/without rendering, tactile synthesis, expert scores."""
        from tactar.sim.bench import run_sim_benchmark

        _emit(run_sim_benchmark(seconds=seconds, all_variations=all_variations), as_json)

    @bench.command("server")
    def server(
        duration_s: Annotated[float, typer.Option(help="measured seconds")] = 8.0,
        viewers: Annotated[int, typer.Option(help="watching clients")] = 10,
        as_json: JsonOpt = False,
    ) -> None:
        """Server on loopback: sensor-to-client latency and load with many viewers."""
        from tactar.bench._util import Figure
        from tactar.server.bench import run_server_benchmark

        r = run_server_benchmark(duration_s=duration_s, viewers=viewers)
        lat, rates = r["arrow_latency_ms"], r["viewer_rates_hz"]
        typer.echo(
            f"server benchmark: 1 controller at 120 Hz + {viewers} viewers (1 slow), "
            f"2 tactile sensors and 2 cameras at 30 Hz, simulated arm; "
            f"{r['cpu_count']} cores, load average {r['loadavg_1min']}"
        )
        typer.echo(
            f"  machine speed reference: cv2.cvtColor BGR->grey 320x240 = "
            f"{r['reference_cvtcolor_us']:.1f} us (compare figures across machines with this)"
        )
        for f in (
            Figure("sensor frame captured -> arrows received, p50", lat["p50"], 3.0, "ms"),
            Figure("sensor frame captured -> arrows received, p99", lat["p99"], 10.0, "ms"),
            Figure("uplink applied", r["uplink_applied_hz"], 119.0, "Hz", higher=True),
            Figure("fast viewer state rate", rates["state"], 59.0, "Hz", higher=True),
            Figure("largest send backlog of a fast client", r["max_pending"]["fast"], 2, "msgs"),
        ):
            typer.echo("  " + f.line())
        typer.echo(
            f"  transport only (packed -> received) p50 {r['arrow_transport_ms']['p50']:.2f} ms; "
            f"round trip p50 {r['rtt_ms']['p50']:.2f} ms; slow client: "
            f"{r['slow_client_dropped']} frames dropped, backlog {r['max_pending']['slow']}; "
            f"server CPU {r['server_cpu_percent']:.0f}% of a core"
        )
        _emit(r, as_json)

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
        from tactar.bench.live import LiveLoad, figures_table, run_live_benchmark

        load = LiveLoad(task=task, seconds=seconds, watchers=watchers, flood_s=flood_s,
                        config=config)
        r = run_live_benchmark(load)
        typer.echo(
            f"live-loop benchmark: tactar serve --task {task} (wrist camera + both pads per arm), "
            f"1 controller at {load.uplink_hz:g} Hz + {watchers} watchers (1 never reads) for "
            f"{seconds:g} s, then a {load.flood_hz:g} Hz ping flood for {flood_s:g} s; "
            f"{r['cpu_count']} cores"
        )
        typer.echo(
            f"  machine speed reference: cv2.cvtColor BGR->grey 320x240 = "
            f"{r['reference_cvtcolor_us']:.1f} us (compare figures across machines with this)"
        )
        for f in figures_table(r):
            typer.echo("  " + f.line())
        typer.echo(
            f"  clutch drops {r['clutch_drops']} (+{r['clutch_drops_in_flood']} in the flood) "
            f"{r['drop_faults']}; engaged {100 * r['engaged_fraction']:.1f}% of states; "
            f"control stalls {r['control_stalls']}; echo round trip p50/p99 "
            f"{r['echo_round_trip_ms'].get('p50')}/{r['echo_round_trip_ms'].get('p99')} ms; "
            f"flood sent {r['flood'].get('rate_hz')} msg/s"
            + (f" until disconnected (code {r['flood']['close_code']}) after "
               f"{r['flood']['closed_after_s']} s" if "closed_after_s" in r["flood"] else "")
            + "; server CPU "
            f"{r['server_cpu_percent']:.0f}% of a core"
        )
        if r["client_errors"]:
            typer.echo(f"  client errors: {r['client_errors']}")
        _emit(r, as_json)

    @bench.command("web")
    def web(
        duration_s: Annotated[float, typer.Option(help="measured seconds per run")] = 5.0,
        as_json: JsonOpt = False,
    ) -> None:
        """WebXR page in headless Chromium: per-frame JS work, heap growth, uplink rate."""
        from tactar.web_bench import run_web_benchmark

        _emit(run_web_benchmark(duration_s=duration_s), as_json)

    @bench.command("record")
    def record(
        duration_s: Annotated[float, typer.Option(help="recording seconds")] = 10.0,
        export_seconds: Annotated[float, typer.Option(help="episode length to export")] = 30.0,
        as_json: JsonOpt = False,
    ) -> None:
        """Recorder drops and writer CPU; zarr export speed."""
        from tactar.record.bench import run_record_benchmark

        _emit(run_record_benchmark(duration_s=duration_s, export_seconds=export_seconds), as_json)

    @bench.command("policy")
    def policy(
        device: Annotated[str, typer.Option(help="torch device")] = "cpu",
        as_json: JsonOpt = False,
    ) -> None:
        """RDP: slow and fast policy inference time, training steps per second."""
        from tactar.bench._util import Figure
        from tactar.policy.bench import run_policy_benchmark

        r = run_policy_benchmark(device=device)
        typer.echo(
            f"policy benchmark: default-size networks, 1 arm, 2 tactile sensors; {device}, "
            f"{r['torch_threads']} torch threads on {r['cpu_count']} cores"
        )
        for name in ("tactile", "tactile+camera"):
            f = r[name]
            for fig in (
                Figure(f"{name}: slow policy (plan a chunk), p50", f["plan_ms"]["p50"], 100.0,
                       "ms"),
                Figure(f"{name}: fast policy (one action), p50", f["act_ms"]["p50"], 1.0, "ms"),
                Figure(f"{name}: fast policy (one action), p99", f["act_ms"]["p99"], 1.0, "ms"),
            ):
                typer.echo("  " + fig.line())
            speed = f["train_steps_per_s"]
            typer.echo(
                f"  {name}: {f['parameters']:,} parameters; training at batch 64: tokenizer "
                f"{speed['tokenizer']:.0f} steps/s, slow policy {speed['diffusion']:.1f} steps/s"
            )
        typer.echo("  reference: the paper on an RTX 4090: slow policy 100 ms, fast policy < 1 ms")
        _emit(r, as_json)

    app.add_typer(bench, name="bench")
