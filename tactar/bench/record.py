"""Recording and export benchmarks (``tactar bench record``).

Recording: 2 tactile sensors (markers + arrows + JPEG image) at 30 Hz, 2 JPEG cameras at
30 Hz and one arm (state + command) at 120 Hz, each from its own thread paced by the wall
clock, as in the server. Targets: 0 dropped messages, writer thread CPU <= 15 % of a core.

Export: an episode with one 240x320 camera, 2 tactile sensors and one arm, exported to
zarr at 24 Hz. Target: >= 20x real time per core (episode seconds / export CPU seconds).
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tactar.bench._result import BenchResult
from tactar.bench._util import Figure, machine_reference_us
from tactar.geometry import Transform, quat_from_axis_angle
from tactar.record import Recorder, RecorderConfig, SensorInfo
from tactar.robot import ArmState
from tactar.tactile import MarkerFrame, MarkerTracker, load_profile, marker_arrows
from tactar.tactile.synth import synthetic_sequence

TARGET_WRITER_CPU = 0.15
TARGET_EXPORT_RT = 20.0


def _tactile_material(n: int = 60) -> tuple[list[MarkerFrame], list[bytes], Any]:
    profile = load_profile("gelsight-mini")
    seq = synthetic_sequence(profile, "shear", n_frames=n, degraded=True)
    tracker = MarkerTracker(profile)
    frames = [tracker.update(img, time_ns=0, index=i) for i, img in enumerate(seq.images)]
    jpegs = [
        cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes() for img in seq.images
    ]
    return frames, jpegs, profile


def _camera_jpegs(size_wh: tuple[int, int], n: int = 30, seed: int = 0) -> list[bytes]:
    """Smooth textured frames (a JPEG of realistic size, not noise)."""
    rng = np.random.default_rng(seed)
    w, h = size_wh
    base = cv2.resize(
        rng.integers(0, 255, (h // 16, w // 16, 3), dtype=np.uint8),
        (w, h),
        interpolation=cv2.INTER_CUBIC,
    )
    out = []
    for i in range(n):
        img = np.roll(base, 4 * i, axis=1)
        cv2.circle(img, (w // 2 + 3 * i, h // 2), h // 6, (40, 200, 40), -1)
        out.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())
    return out


def _arm_state(t_ns: int) -> ArmState:
    s = t_ns * 1e-9
    T = Transform(
        position=np.array([0.4 + 0.05 * np.sin(s), 0.02 * np.cos(s), 0.2]),
        quat_wxyz=quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.1 * s),
    )
    return ArmState(
        time_ns=t_ns,
        T_world_tcp=T,
        wrench_tcp=np.array([0, 0, -5 + np.sin(7 * s), 0, 0, 0.1]),
        gripper_width_m=0.03,
        gripper_force_n=20.0,
        T_world_target=T,
        holding=False,
    )


def _paced(rate_hz: float, stop: threading.Event, fn: Any) -> threading.Thread:
    def run() -> None:
        period = 1.0 / rate_hz
        k = 0
        t0 = time.monotonic()
        while not stop.is_set():
            fn(k, time.monotonic_ns())
            k += 1
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                stop.wait(delay)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def bench_recording(duration_s: float = 10.0, out_dir: Path | None = None) -> dict[str, Any]:
    frames, tactile_jpegs, profile = _tactile_material()
    arrows = [marker_arrows(profile, f) for f in frames]
    cams = {
        "wrist": _camera_jpegs((640, 480), seed=1),
        "external": _camera_jpegs((640, 480), seed=2),
    }
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out_dir or tmp)
        cfg = RecorderConfig(
            out_dir=folder,
            task="bench",
            sensors={"left": SensorInfo("gelsight-mini"), "right": SensorInfo("gelsight-mini")},
            cameras=tuple(cams),
        )
        stop = threading.Event()
        with Recorder(cfg) as rec:
            rec.start_episode()
            cpu0, wall0 = time.process_time(), time.perf_counter()
            writer0 = rec.stats().writer_cpu_s

            def state(k: int, t: int) -> None:
                st = _arm_state(t)
                rec.write_arm_state("main", st)
                rec.write_command("main", st.T_world_tcp, 0.03, t)

            def tactile(name: str):
                def fn(k: int, t: int) -> None:
                    i = k % len(frames)
                    f = frames[i]
                    mf = MarkerFrame(
                        t, k, f.reference_px, f.flow_px, f.valid, f.inferred, True, f.image_size
                    )
                    rec.write_marker_frame(name, mf, arrows[i])
                    rec.write_image(name, jpeg=tactile_jpegs[i], time_ns=t, tactile=True)

                return fn

            def camera(name: str):
                def fn(k: int, t: int) -> None:
                    rec.write_image(name, jpeg=cams[name][k % len(cams[name])], time_ns=t)

                return fn

            threads = [
                _paced(120.0, stop, state),
                _paced(30.0, stop, tactile("left")),
                _paced(30.0, stop, tactile("right")),
                _paced(30.0, stop, camera("wrist")),
                _paced(30.0, stop, camera("external")),
            ]
            time.sleep(duration_s)
            stop.set()
            for th in threads:
                th.join()
            info = rec.stop_episode("unknown")
            wall = time.perf_counter() - wall0
            cpu = time.process_time() - cpu0
            writer_cpu = rec.stats().writer_cpu_s - writer0
            assert info is not None
            messages = sum(info.messages.values())
            size = info.bytes
    return {
        "record_duration_s": round(wall, 2),
        "record_messages": messages,
        "record_messages_per_s": round(messages / wall, 1),
        "record_dropped": info.dropped_total,
        "record_writer_cpu_fraction": round(writer_cpu / wall, 4),
        "record_writer_cpu_target": TARGET_WRITER_CPU,
        "record_process_cpu_fraction": round(cpu / wall, 4),
        "record_mb_per_s": round(size / wall / 1e6, 2),
    }


def write_synthetic_episode(
    folder: Path,
    *,
    seconds: float = 30.0,
    camera_wh: tuple[int, int] = (320, 240),
    task: str = "bench",
    sensors: tuple[str, ...] = ("left", "right"),
) -> Path:
    """An episode written as fast as possible with synthetic timestamps (120 Hz arm,
    30 Hz tactile and camera); returns the file."""
    frames, _, _ = _tactile_material()
    cam = _camera_jpegs(camera_wh, seed=3)
    cfg = RecorderConfig(
        out_dir=folder,
        task=task,
        fsync=False,
        sensors={s: SensorInfo("gelsight-mini") for s in sensors},
    )
    now = {"t": 1_000_000_000}
    with Recorder(cfg, clock=lambda: now["t"], clock_name="synthetic") as rec:
        rec.start_episode()
        for k in range(int(seconds * 120)):
            t = 1_000_000_000 + k * 1_000_000_000 // 120
            now["t"] = t
            st = _arm_state(t)
            rec.write_arm_state("main", st)
            rec.write_command("main", st.T_world_tcp, 0.03, t)
            if k % 4 == 0:
                j = k // 4
                f = frames[j % len(frames)]
                for s in sensors:
                    rec.write_marker_frame(
                        s,
                        MarkerFrame(
                            t + 2_000_000,
                            j,
                            f.reference_px,
                            f.flow_px,
                            f.valid,
                            f.inferred,
                            True,
                            f.image_size,
                        ),
                    )
                rec.write_image("wrist", jpeg=cam[j % len(cam)], time_ns=t + 5_000_000)
            if k % 1000 == 0:
                time.sleep(0.05)  # let the writer keep up: this is not the drop test
        info = rec.stop_episode("success")
    assert info is not None and info.dropped_total == 0, info
    return info.path


def bench_export(seconds: float = 30.0) -> dict[str, Any]:
    from tactar.export import ExportConfig, export_zarr

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "rec"
        write_synthetic_episode(folder, seconds=seconds)
        import zarr  # noqa: F401  - import cost is not export cost

        cpu0, wall0 = time.process_time(), time.perf_counter()
        report = export_zarr(folder, Path(tmp) / "out.zarr", ExportConfig(progress=False))
        cpu = time.process_time() - cpu0
        wall = time.perf_counter() - wall0
    rec_s = report.recorded_s
    return {
        "export_episode_s": round(rec_s, 2),
        "export_steps": report.total_steps,
        "export_wall_s": round(wall, 3),
        "export_cpu_s": round(cpu, 3),
        "export_realtime_per_core": round(rec_s / cpu, 1),
        "export_realtime_wall": round(rec_s / wall, 1),
        "export_realtime_target": TARGET_EXPORT_RT,
    }


def run(*, duration_s: float = 10.0, export_seconds: float = 30.0) -> BenchResult:
    """Both benchmarks: recording drops and writer CPU, then the export speed."""
    reference_us = machine_reference_us()  # before the load: how fast this machine is now
    results = {**bench_recording(duration_s), **bench_export(export_seconds)}
    results["record_ok"] = (
        results["record_dropped"] == 0
        and results["record_writer_cpu_fraction"] <= TARGET_WRITER_CPU
    )
    results["export_ok"] = results["export_realtime_per_core"] >= TARGET_EXPORT_RT
    results["cpu_count"] = os.cpu_count()
    figures = [
        Figure("recording: dropped messages", results["record_dropped"], 0, "msgs"),
        Figure("recording: writer thread CPU", 100 * results["record_writer_cpu_fraction"],
               100 * TARGET_WRITER_CPU, "%"),
        Figure("export to zarr: episode seconds per export CPU second",
               results["export_realtime_per_core"], TARGET_EXPORT_RT, "x", higher=True),
    ]
    notes = [
        f"recording: {results['record_messages']} messages in {results['record_duration_s']} s "
        f"({results['record_messages_per_s']} msg/s, {results['record_mb_per_s']} MB/s); "
        f"whole process CPU {100 * results['record_process_cpu_fraction']:.0f}% of a core",
        f"export: {results['export_episode_s']} s episode, {results['export_steps']} steps in "
        f"{results['export_wall_s']} s wall / {results['export_cpu_s']} s CPU "
        f"({results['export_realtime_wall']}x real time on the wall clock)",
    ]
    return BenchResult(
        title=(
            f"record benchmark: 2 tactile sensors (markers + arrows + JPEG) and 2 JPEG cameras "
            f"640x480 at 30 Hz, 1 arm at 120 Hz for {duration_s:g} s; zarr export at 24 Hz of "
            f"a {export_seconds:g} s episode (1 camera 320x240, 2 sensors, 1 arm); "
            f"{os.cpu_count()} cores"
        ),
        figures=figures,
        notes=notes,
        data=results,
        reference_us=reference_us,
    )
