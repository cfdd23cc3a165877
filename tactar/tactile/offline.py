"""Offline tracking of a video or image folder into ``flow.npz`` (the ``tactar track`` tool).

``flow.npz`` (keep this contract): ``reference`` (N, 2) float pixel positions of the markers
in frame 0, ``flow`` (T, N, 2) float pixel displacement for every frame including frame 0,
``valid`` (T, N) bool. Extra keys: ``inferred`` (T, N), ``frame_valid`` (T,),
``time_ns`` (T,) int64, ``image_size`` (2,) [width, height], ``grid_index`` (N, 2)
[row, col], ``sensor`` (the profile name).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from tactar.camera import ImageFolderSource, VideoFileSource, open_source
from tactar.errors import InputError
from tactar.tactile._image import to_working_image
from tactar.tactile._profile import SensorProfile
from tactar.tactile.track import MarkerTracker, TrackerConfig


@dataclass(frozen=True)
class TrackResult:
    sensor: str
    reference: NDArray[np.float64]
    flow: NDArray[np.float64]
    valid: NDArray[np.bool_]
    inferred: NDArray[np.bool_]
    frame_valid: NDArray[np.bool_]
    time_ns: NDArray[np.int64]
    image_size: tuple[int, int]
    grid_index: NDArray[np.intp]
    seconds: float
    """Wall time spent detecting and tracking (excludes decoding and writing)."""

    @property
    def frames(self) -> int:
        return int(self.flow.shape[0])

    def save(self, path: str | Path) -> Path:
        """Write ``flow.npz`` atomically (a partial file never replaces a good one)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".partial.npz")
        np.savez_compressed(
            tmp,
            reference=self.reference,
            flow=self.flow,
            valid=self.valid,
            inferred=self.inferred,
            frame_valid=self.frame_valid,
            time_ns=self.time_ns,
            image_size=np.asarray(self.image_size, dtype=np.int64),
            grid_index=self.grid_index,
            sensor=np.str_(self.sensor),
        )
        tmp.replace(path)
        return path


def load_flow(path: str | Path) -> dict[str, NDArray]:
    """Read a ``flow.npz`` and check the contract keys and shapes."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{path} is not a flow file: {exc}") from exc
    for key in ("reference", "flow", "valid"):
        if key not in out:
            raise InputError(f"{path} has no {key!r} array; not a tactar flow file")
    t, n = out["flow"].shape[:2]
    if out["reference"].shape != (n, 2) or out["valid"].shape != (t, n):
        raise InputError(f"{path}: reference/flow/valid shapes disagree")
    return out


def draw_overlay(
    image: NDArray[np.uint8],
    reference: NDArray[np.float64],
    flow: NDArray[np.float64],
    valid: NDArray[np.bool_],
    *,
    scale: float = 3.0,
) -> NDArray[np.uint8]:
    """Arrows from D0 to D0 + scale*F; green = detected, orange = inferred."""
    canvas = (image.copy() if image.ndim == 3
              else cast("NDArray[np.uint8]", cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)))
    for (x0, y0), (dx, dy), ok in zip(reference, flow, valid, strict=True):
        colour = (60, 220, 60) if ok else (0, 140, 255)
        start = (round(x0 * 16), round(y0 * 16))
        end = (round((x0 + scale * dx) * 16), round((y0 + scale * dy) * 16))
        cv2.arrowedLine(canvas, start, end, colour, 1, cv2.LINE_AA, shift=4, tipLength=0.25)
    return canvas


def track_frames(
    frames: Iterable[tuple[NDArray[np.uint8], int]],
    profile: SensorProfile,
    *,
    config: TrackerConfig | None = None,
    reset_at: Iterable[int] = (),
    overlay: cv2.VideoWriter | None = None,
    progress: object | None = None,
) -> TrackResult:
    """Track (image, time_ns) pairs; the first image is the unloaded reference."""
    tracker = MarkerTracker(profile, config)
    resets = set(reset_at)
    flows: list[NDArray[np.float64]] = []
    valids: list[NDArray[np.bool_]] = []
    inferred: list[NDArray[np.bool_]] = []
    frame_valid: list[bool] = []
    times: list[int] = []
    busy = 0.0
    reference = None
    for index, (raw, time_ns) in enumerate(frames):
        image = to_working_image(raw, profile)
        if index in resets:
            tracker.reset_reference()
        started = time.perf_counter()
        frame = tracker.update(image, time_ns=time_ns, index=index)
        busy += time.perf_counter() - started
        if reference is None:
            reference = frame.reference_px
        flows.append(frame.flow_px + (frame.reference_px - reference))
        valids.append(frame.valid)
        inferred.append(frame.inferred)
        frame_valid.append(frame.frame_valid)
        times.append(time_ns)
        if overlay is not None:
            overlay.write(draw_overlay(image, frame.reference_px, frame.flow_px, frame.valid))
        if progress is not None:
            progress.update(1)  # type: ignore[attr-defined]
    if reference is None:
        raise InputError("the input holds no frames")
    grid = tracker.grid_index
    assert grid is not None
    return TrackResult(
        sensor=profile.name,
        reference=reference,
        flow=np.stack(flows),
        valid=np.stack(valids),
        inferred=np.stack(inferred),
        frame_valid=np.asarray(frame_valid),
        time_ns=np.asarray(times, dtype=np.int64),
        image_size=(profile.image_shape[1], profile.image_shape[0]),
        grid_index=grid,
        seconds=busy,
    )


def track_input(
    input_path: str | Path,
    profile: SensorProfile,
    *,
    config: TrackerConfig | None = None,
    reset_at: Iterable[int] = (),
    video_out: str | Path | None = None,
    show_progress: bool = False,
) -> TrackResult:
    """Track a video file or image folder (frame 0 = unloaded reference)."""
    source = open_source(input_path)
    if not isinstance(source, VideoFileSource | ImageFolderSource):
        raise InputError(f"{input_path}: offline tracking needs a video file or an image folder")
    writer = None
    tmp_video: Path | None = None
    with source:
        total = source.frame_count
        if video_out is not None:
            video_out = Path(video_out)
            tmp_video = video_out.with_name(video_out.stem + ".partial" + video_out.suffix)
            height, width = profile.image_shape
            writer = cv2.VideoWriter(
                str(tmp_video), cv2.VideoWriter.fourcc(*"mp4v"), profile.fps, (width, height)
            )
            if not writer.isOpened():
                raise InputError(f"cannot write a video to {video_out}")
        progress = None
        if show_progress:
            from tqdm import tqdm

            progress = tqdm(total=total, unit="frame", desc="tracking", leave=False, disable=None)
        try:
            result = track_frames(
                ((f.image, f.time_ns) for f in source),
                profile,
                config=config,
                reset_at=reset_at,
                overlay=writer,
                progress=progress,
            )
        finally:
            if progress is not None:
                progress.close()
            if writer is not None:
                writer.release()
    if tmp_video is not None and video_out is not None:
        tmp_video.replace(video_out)
    return result
