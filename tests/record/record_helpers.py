"""Real episode files written by the real recorder from synthetic inputs (no mocks)."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from tactar.camera import Frame
from tactar.geometry import Transform, quat_from_axis_angle
from tactar.record import EpisodeInfo, Recorder, RecorderConfig, SensorInfo
from tactar.robot import ArmState
from tactar.tactile import MarkerFrame, MarkerTracker, load_profile
from tactar.tactile.synth import synthetic_sequence

T0_NS = 5_000_000_000
ARM_HZ = 120.0
SENSOR_HZ = 30.0
CAMERA_HZ = 30.0
COMMAND_LEAD_M = np.array([0.0, 0.0, -0.004])  # commands lead the measured pose down by 4 mm


@functools.lru_cache(maxsize=1)
def tracked_frames() -> tuple[tuple[MarkerFrame, ...], tuple[np.ndarray, ...]]:
    """Synthetic GelSight images (a shear) tracked by the real tracker."""
    profile = load_profile("gelsight-mini")
    seq = synthetic_sequence(profile, "shear", n_frames=30)
    tracker = MarkerTracker(profile)
    frames = tuple(tracker.update(img, time_ns=0, index=i) for i, img in enumerate(seq.images))
    return frames, tuple(seq.images)


def arm_position(t_ns: int | np.ndarray) -> np.ndarray:
    """Measured TCP position: linear in time (so interpolation is exact)."""
    s = (np.asarray(t_ns, dtype=np.float64) - T0_NS) * 1e-9
    return np.stack([0.4 + 0.05 * s, 0.01 * s, 0.3 - 0.02 * s], axis=-1)


def arm_force(t_ns: int | np.ndarray) -> np.ndarray:
    s = (np.asarray(t_ns, dtype=np.float64) - T0_NS) * 1e-9
    return 5.0 + 2.0 * np.sin(2 * np.pi * 1.5 * s)


def camera_image(index: int) -> np.ndarray:
    """A 480x640 frame whose grey level encodes its index (survives JPEG + resize)."""
    img = np.full((480, 640, 3), (index * 7) % 250, dtype=np.uint8)
    return img


def write_episode(
    folder: Path,
    *,
    seconds: float = 2.0,
    task: str = "wipe",
    label: str = "success",
    sensors: Sequence[str] = ("left",),
    cameras: Sequence[str] = ("wrist",),
    camera_gap_s: tuple[float, float] | None = None,
    t0_ns: int = T0_NS,
    metadata: dict | None = None,
    chunk_max_bytes: int = 4 << 20,
) -> EpisodeInfo:
    """One episode with synthetic capture times: arm 120 Hz, tactile and camera 30 Hz."""
    frames, images = tracked_frames()
    cfg = RecorderConfig(
        out_dir=folder,
        task=task,
        overflow="wait",
        fsync=False,
        sensors={s: SensorInfo("gelsight-mini") for s in sensors},
        cameras=tuple(cameras),
        chunk_max_bytes=chunk_max_bytes,
    )
    clock = {"t": t0_ns}
    with Recorder(cfg, clock=lambda: clock["t"], clock_name="test") as rec:
        rec.start_episode(metadata=metadata or {"notes": "synthetic"})
        n = round(seconds * ARM_HZ)
        for k in range(n):
            t = t0_ns + round(k * 1e9 / ARM_HZ)
            clock["t"] = t
            p = arm_position(t)
            T = Transform(position=p, quat_wxyz=quat_from_axis_angle(np.array([0, 0, 1.0]), 0.2))
            wrench = np.array([0.0, 0.0, -arm_force(t), 0.0, 0.0, 0.0])
            rec.write_arm_state(
                "main",
                ArmState(
                    time_ns=t,
                    T_world_tcp=T,
                    wrench_tcp=wrench,
                    gripper_width_m=0.03,
                    gripper_force_n=12.0,
                    T_world_target=T,
                    holding=False,
                ),
            )
            target = Transform(position=p + COMMAND_LEAD_M, quat_wxyz=T.quat_wxyz)
            rec.write_command("main", target, 0.025, t)
            if k % 4 == 0:
                j = k // 4
                ts = t + 2_000_000
                f = frames[j % len(frames)]
                for s in sensors:
                    rec.write_marker_frame(
                        s,
                        MarkerFrame(
                            ts,
                            j,
                            f.reference_px,
                            f.flow_px,
                            f.valid,
                            f.inferred,
                            True,
                            f.image_size,
                        ),
                    )
                    rec.write_image(s, Frame(images[j % len(images)], ts, j), tactile=True)
                in_gap = camera_gap_s is not None and (
                    camera_gap_s[0] <= (t - t0_ns) * 1e-9 < camera_gap_s[1]
                )
                for c in cameras:
                    if not in_gap:
                        jpeg = cv2.imencode(".jpg", camera_image(j))[1].tobytes()
                        rec.write_image(c, jpeg=jpeg, time_ns=t + 5_000_000)
        info = rec.stop_episode(label, score=1.0 if label == "success" else 0.0)
    assert info is not None
    return info
