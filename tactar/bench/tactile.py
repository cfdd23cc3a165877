"""``tactar bench tactile``: speed, accuracy and identity of the marker tracker.

Figures (issue "Tactile pipeline"): on one core, 320x240 GelSight Mini, 63 markers,
detect + track median <= 0.5 ms and p99 <= 1 ms (also with 10% of markers missing);
flow RMS <= 0.1 px clean, <= 0.25 px degraded; 0 swaps at shear 1.5 pitch and twist 30 deg.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from tactar.bench._result import BenchResult
from tactar.bench._util import Figure, machine_reference_us, percentiles_ms, pin_one_core
from tactar.tactile import MarkerTracker, SensorProfile, TrackerConfig, load_profile
from tactar.tactile.synth import (
    SequenceKind,
    SyntheticSequence,
    TactileImageRenderer,
    synthetic_sequence,
)

REAL_VIDEO = (
    Path(__file__).resolve().parents[2].parent / "shared/data/real/gelsight_mini_example.avi"
)


def rotation_sequence(
    profile: SensorProfile, *, max_angle_rad: float, n_frames: int = 60, degraded: bool = False
) -> SyntheticSequence:
    """The whole marker grid twisted about the image centre, ramping to ``max_angle_rad``.

    Harder than a local twist: corner markers travel ~2.6 pitch at 30 degrees.
    """
    from tactar.tactile.synth import reference_grid

    reference = reference_grid(profile)
    height, width = profile.image_shape
    centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    renderer = TactileImageRenderer(
        profile,
        seed=3,
        blur_sigma_px=1.0 if degraded else 0.0,
        noise_sigma=7.0 / 255.0 if degraded else 0.0,
        uneven_lighting=0.5 if degraded else 0.0,
    )
    angles = max_angle_rad * np.linspace(0.0, 1.0, n_frames) ** 2
    positions = np.empty((n_frames, reference.shape[0], 2))
    for t, a in enumerate(angles):
        c, s = np.cos(a), np.sin(a)
        positions[t] = (reference - centre) @ np.array([[c, -s], [s, c]]).T + centre
    # markers rotated out of the image are not visible
    inside = (
        (positions[..., 0] > 2)
        & (positions[..., 0] < width - 3)
        & (positions[..., 1] > 2)
        & (positions[..., 1] < height - 3)
    )
    images = np.stack(
        [renderer.render(p, visible=v) for p, v in zip(positions, inside, strict=True)]
    )
    return SyntheticSequence(
        images=images, positions=positions, reference=reference, visible=inside
    )


def evaluate(profile: SensorProfile, seq: SyntheticSequence) -> dict[str, float]:
    """Run the tracker over a sequence; errors against ground truth, swaps, timings."""
    tracker = MarkerTracker(profile, TrackerConfig(auto_rezero_s=None))
    times: list[int] = []
    sq_err: list[np.ndarray] = []
    swapped = np.zeros(seq.reference.shape[0], bool)
    truth_flow = seq.positions - seq.reference
    for t, image in enumerate(seq.images):
        start = time.perf_counter_ns()
        frame = tracker.update(image, time_ns=t)
        if t > 0:
            times.append(time.perf_counter_ns() - start)
        detected = frame.valid & seq.visible[t]
        sq_err.append(((frame.flow_px - truth_flow[t])[detected] ** 2).sum(axis=1))
        tracked = frame.reference_px + frame.flow_px
        # identity: the true marker nearest to each tracked one must be itself
        d = np.linalg.norm(tracked[:, None, :] - seq.positions[t][None, :, :], axis=-1)
        visible = seq.visible[t]
        swapped |= visible & (np.argmin(d, axis=1) != np.arange(d.shape[0]))
    errors = np.concatenate(sq_err)
    median_ms, p99_ms = percentiles_ms(times)
    return {
        "rms_px": float(np.sqrt(errors.mean())),
        "swaps": int(swapped.sum()),
        "median_ms": median_ms,
        "p99_ms": p99_ms,
        "max_true_flow_px": float(np.linalg.norm(truth_flow, axis=-1).max()),
    }


def run(*, frames: int = 400, real_video: Path | None = None) -> BenchResult:
    """Measure the tactile figures (one core)."""
    pinned = pin_one_core()
    speed_us = machine_reference_us()  # before the load: how fast this machine is now
    profile = load_profile("gelsight-mini")
    assert profile.markers is not None
    pitch = profile.markers.pitch_px
    per = max(frames // 4, 20)
    speed_kinds: tuple[SequenceKind, ...] = ("poke", "slide", "shear", "press")
    speed_seqs = {
        "all found": [
            synthetic_sequence(profile, kind, n_frames=per, seed=i, degraded=True)
            for i, kind in enumerate(speed_kinds)
        ],
        "10% missing": [
            synthetic_sequence(profile, kind, n_frames=per, seed=10 + i, degraded=True, dropout=0.1)
            for i, kind in enumerate(speed_kinds)
        ],
    }
    figures: list[Figure] = []
    results: dict[str, object] = {"pinned": pinned}
    for label, seqs in speed_seqs.items():
        stats = [evaluate(profile, s) for s in seqs]
        # pool the per-frame times by re-running once more for a stable distribution
        times: list[int] = []
        for s in seqs:
            tracker = MarkerTracker(profile, TrackerConfig(auto_rezero_s=None))
            tracker.update(s.images[0])
            for image in s.images[1:]:
                start = time.perf_counter_ns()
                tracker.update(image)
                times.append(time.perf_counter_ns() - start)
        median_ms, p99_ms = percentiles_ms(times)
        missing = float(np.mean([(~s.visible[1:]).mean() for s in seqs]))
        results[label] = {
            "median_ms": median_ms,
            "p99_ms": p99_ms,
            "missing": missing,
            "rms_px": float(np.mean([x["rms_px"] for x in stats])),
        }
        figures.append(
            Figure(f"detect+track median, {label} ({missing:.0%} hidden)", median_ms, 0.5, "ms")
        )
        figures.append(Figure(f"detect+track p99, {label}", p99_ms, 1.0, "ms"))

    accuracy = {}
    accuracy_kinds: tuple[SequenceKind, ...] = ("press", "shear", "twist", "slide", "poke")
    for degraded, target in ((False, 0.1), (True, 0.25)):
        label = "degraded" if degraded else "clean"
        stats = [
            evaluate(profile, synthetic_sequence(profile, kind, seed=20 + i, degraded=degraded))
            for i, kind in enumerate(accuracy_kinds)
        ]
        rms = float(np.sqrt(np.mean([x["rms_px"] ** 2 for x in stats])))
        accuracy[label] = rms
        figures.append(Figure(f"flow RMS error, {label}", rms, target, "px"))
    results["accuracy"] = accuracy

    identity = {}
    shear = evaluate(
        profile,
        synthetic_sequence(profile, "shear", amplitude=1.5, n_frames=60, seed=30, degraded=True),
    )
    identity["shear 1.5 pitch"] = shear
    twist_local = evaluate(
        profile,
        synthetic_sequence(
            profile, "twist", amplitude=np.radians(30), n_frames=60, seed=31, degraded=True
        ),
    )
    identity["local twist 30 deg"] = twist_local
    twist_grid = evaluate(
        profile, rotation_sequence(profile, max_angle_rad=np.radians(30), degraded=True)
    )
    identity["whole-gel twist 30 deg"] = twist_grid
    for name, st in identity.items():
        figures.append(
            Figure(
                f"swaps, {name} (max flow {st['max_true_flow_px'] / pitch:.1f} pitch)",
                st["swaps"],
                0,
                "count",
            )
        )
    results["identity"] = identity

    notes = [
        "reference: GelSight find_marker 0.2-0.3 ms all found, 5-40 ms with 3-6 missing; "
        "the paper's tracking ~10 ms"
    ]
    video = real_video or REAL_VIDEO
    if video.is_file():
        summary = real_video_summary(video)
        results["real"] = summary
        notes.append(
            f"real GelSight Mini video: {summary['frames']} frames, {summary['markers']} "
            f"markers, {summary['frames_per_s']:.0f} frames/s, max flow "
            f"{summary['max_flow_px']:.1f} px, mean flow at rest before "
            f"{summary['rest_start_mean_px']:.2f} px / after {summary['rest_end_mean_px']:.2f} px, "
            f"{summary['missing_fraction']:.1%} marker-frames missing"
        )
    results["cpu_count"] = os.cpu_count()
    return BenchResult(
        title=(
            f"tactile benchmark: gelsight-mini 320x240, 63 markers, {frames} frames per timing "
            f"run, one core ({pinned}) of {os.cpu_count()} cores"
        ),
        figures=figures,
        notes=notes,
        data=results,
        reference_us=speed_us,
    )


def real_video_summary(path: Path) -> dict[str, float]:
    """Track the real GelSight Mini recording (uncropped, so the grid is taken as found)."""
    from tactar.tactile.offline import track_input

    profile = load_profile("gelsight-mini")
    result = track_input(path, profile, config=TrackerConfig(grid="auto", auto_rezero_s=None))
    mag = np.linalg.norm(result.flow, axis=-1)
    summary = {
        "frames": result.frames,
        "markers": int(result.reference.shape[0]),
        "frames_per_s": result.frames / max(result.seconds, 1e-9),
        "max_flow_px": float(mag.max()),
        "rest_start_mean_px": float(mag[1:50].mean()),
        "rest_end_mean_px": float(mag[-5:].mean()),
        "missing_fraction": float((~result.valid).mean()),
    }
    return summary
