"""MCAP episodes -> one zarr (format 2) in the diffusion_policy ReplayBuffer layout.

``data/<key>`` arrays are time-first and equally long; ``meta/episode_ends`` (int64) holds
the cumulative episode lengths. Every stream is resampled onto one timeline per episode
(``rate_hz``) by timestamp; gaps are reported, never hidden. Keys, shapes, units and
frames are documented in docs/data.md.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from tactar.errors import InputError
from tactar.record import PART_SUFFIX, BadRecordingError, Episode, episode_topics, load_episode
from tactar.schema import (
    ACTION_KEY,
    TIMESTAMP_KEY,
    Key,
    Stream,
    TopicName,
    dataset_key,
    hold_index,
    interpolate,
    interpolate_quat,
    is_image_key,
    nearest_index,
    parse_topic,
    pose9,
    stream_gaps,
    timeline_ns,
)

FORMAT = "tactar-replay/1"


class ExportError(InputError):
    """The episodes cannot be exported as asked; the message says why and what to do."""


@dataclass(frozen=True)
class ExportConfig:
    """Settings of :func:`export_zarr`.

    Attributes:
        rate_hz: output timeline rate (the paper: 24 Hz).
        image_size_hw: camera images are resized to (height, width).
        align: "interp" (poses, wrench, gripper, flow interpolated between the two
            bracketing samples) or "nearest" (nearest sample everywhere). Images and flags
            always use the nearest sample, commands the latest one sent (zero-order hold).
        episodes: selection, e.g. "0-9,12" (indices in time order) or None for all.
        labels: only export episodes with these labels (e.g. ("success",)); None = all.
        overwrite: replace an existing output (only after the new one is complete).
        skip_bad: skip unreadable episodes and episodes missing a stream (reported)
            instead of failing.
        pca_search: folders searched for ``<profile>.npz`` before the packaged PCAs.
        gap_factor: an interval longer than this many median periods is a gap.
        image_codec: Blosc codec of the image arrays ("lz4": fast, "zstd": ~10 % smaller).
        progress: show a progress bar.
        interventions_only: export only the operator's corrections of a policy: each span
            from an ``intervention_start`` event to its ``intervention_end`` (or the episode's
            end), with ``context_s`` before it, as an episode of its own (HG-DAgger data).
        context_s: seconds of the policy's run kept before each intervention.
    """

    rate_hz: float = 24.0
    image_size_hw: tuple[int, int] = (240, 320)
    align: Literal["interp", "nearest"] = "interp"
    episodes: str | None = None
    labels: Sequence[str] | None = None
    overwrite: bool = False
    skip_bad: bool = False
    pca_search: Sequence[Path] = (Path("calibration/pca"),)
    gap_factor: float = 2.5
    image_codec: Literal["lz4", "zstd"] = "lz4"
    progress: bool = True
    interventions_only: bool = False
    context_s: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= 1000:
            raise ExportError(f"rate must be in (0, 1000] Hz, got {self.rate_hz}")
        h, w = self.image_size_hw
        if h < 8 or w < 8:
            raise ExportError(f"image size must be at least 8x8, got {h}x{w}")
        if self.align not in ("interp", "nearest"):
            raise ExportError(f"align must be interp or nearest, got {self.align!r}")
        if not 0.0 <= self.context_s <= 60.0:
            raise ExportError(f"context must be in [0, 60] s, got {self.context_s}")


@dataclass(frozen=True)
class EpisodeReport:
    """One exported (or skipped) episode.

    Attributes:
        source: the MCAP file.
        task, label: from its metadata.
        steps: timeline steps written (0 when skipped).
        start_s: first step on the recording clock, s.
        duration_s: exported span.
        trimmed_s: recorded time left out at the start and end (a stream started later
            or stopped earlier than the others).
        gaps: per stream, see :class:`tactar.schema.StreamGaps`.
        salvaged: read from an unfinished file up to its last complete chunk.
        note: why it was skipped, or what was filled in.
    """

    source: str
    task: str
    label: str
    steps: int
    start_s: float
    duration_s: float
    trimmed_s: tuple[float, float]
    gaps: list[dict[str, Any]]
    salvaged: bool
    note: str = ""


@dataclass
class ExportReport:
    """Outcome of :func:`export_zarr`.

    Attributes:
        output: the zarr folder.
        episodes: exported episodes.
        skipped: skipped episodes (``skip_bad``) with the reason in ``note``.
        keys: ``data/<key>`` -> (shape, dtype).
        seconds: wall time of the export.
        recorded_s: total exported episode time.
    """

    output: Path
    episodes: list[EpisodeReport] = field(default_factory=list)
    skipped: list[EpisodeReport] = field(default_factory=list)
    keys: dict[str, tuple[tuple[int, ...], str]] = field(default_factory=dict)
    seconds: float = 0.0
    recorded_s: float = 0.0

    @property
    def total_steps(self) -> int:
        return sum(e.steps for e in self.episodes)

    @property
    def real_time_factor(self) -> float:
        return self.recorded_s / self.seconds if self.seconds > 0 else float("inf")

    @property
    def total_gaps(self) -> int:
        return sum(g["gaps"] for e in self.episodes for g in e.gaps)


# ------------------------------------------------------------------------ discovery


def find_episodes(folder: str | Path) -> list[Path]:
    """Episode files of a folder in time (name) order: ``*.mcap`` and unfinished
    ``*.mcap.part`` (skipped when the finished or repaired ``.mcap`` exists)."""
    folder = Path(folder)
    if not folder.exists():
        raise ExportError(f"{folder}: no such folder")
    if folder.is_file():
        return [folder]
    done = {p.name for p in folder.glob("*.mcap")}
    parts = [
        p
        for p in folder.glob(f"*.mcap{PART_SUFFIX}")
        if p.name.removesuffix(PART_SUFFIX) not in done
    ]
    files = sorted([*folder.glob("*.mcap"), *parts], key=lambda p: p.name)
    return [p for p in files if not p.name.startswith(".")]


def select(paths: list[Path], spec: str | None) -> list[Path]:
    """Apply an episode selection such as ``"0-4,7"`` (indices) or a name substring."""
    if not spec:
        return paths
    chosen: list[Path] = []
    for part in (s.strip() for s in spec.split(",") if s.strip()):
        m = re.fullmatch(r"(-?\d+)(?:-(\d+))?", part)
        if m:
            a = int(m.group(1))
            b = int(m.group(2)) if m.group(2) else a
            if a < 0:
                a = b = len(paths) + a
            if not (0 <= a <= b < len(paths)):
                raise ExportError(f"episode range {part!r} is outside 0..{len(paths) - 1}")
            chosen.extend(paths[a : b + 1])
        else:
            hits = [p for p in paths if part in p.name]
            if not hits:
                raise ExportError(f"no episode matches {part!r}")
            chosen.extend(hits)
    seen: set[Path] = set()
    return [p for p in chosen if not (p in seen or seen.add(p))]  # type: ignore[func-returns-value]


_LABELS = {Stream.ARM_STATE: "arm", Stream.COMMAND: "command", Stream.MARKERS: "markers",
           Stream.CAMERA: "camera", Stream.OBJECT_POSE: "object"}
"""The exported streams, as reports name them (``arm/main``, ``markers/left``, ...)."""


def _streams_of_topics(topics: list[str]) -> set[TopicName]:
    parsed = (parse_topic(t) for t in topics)
    return {p for p in parsed if p is not None and p.stream in _LABELS}


def describe_stream(s: TopicName) -> str:
    """``arm/main``, ``markers/left``, ``camera/wrist``, ``command/main``."""
    return f"{_LABELS[s.stream]}/{s.name}"


def episode_streams(path: Path) -> set[TopicName]:
    """The exportable streams of a file (arm states, commands, markers, cameras)."""
    return _streams_of_topics(episode_topics(path))


# --------------------------------------------------------------------------- episode


class ImageSteps:
    """The images of one camera at the timeline steps, decoded one at a time as they are
    written (no (T, H, W, 3) array is ever held: fresh memory costs more than decoding).

    Iterating yields (H, W, 3) uint8 RGB frames; a frame repeated on consecutive steps is
    decoded once.
    """

    def __init__(self, track: Any, index: NDArray[np.intp], size_hw: tuple[int, int]) -> None:
        self.track, self.index, self.size_hw = track, index, size_hw
        self.shape = (len(index), size_hw[0], size_hw[1], 3)
        self.dtype = np.dtype(np.uint8)

    def __len__(self) -> int:
        return len(self.index)

    def __iter__(self) -> Any:
        import cv2

        last, rgb = -1, None
        for i in self.index:
            if i != last:
                rgb = self.track.decode(int(i), size_hw=self.size_hw)
                cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB, dst=rgb)
                last = i
            yield rgb


class _EpisodeArrays:
    """Resamples one decoded episode onto its timeline."""

    def __init__(self, ep: Episode, streams: set[TopicName], cfg: ExportConfig,
                 pcas: dict[str, Any]):
        self.ep, self.streams, self.cfg, self.pcas = ep, streams, cfg, pcas

    def _names(self, stream: Stream) -> list[str]:
        return sorted(s.name for s in self.streams if s.stream is stream)

    def window(self) -> tuple[int, int, tuple[float, float]]:
        tracks = [self._times(s) for s in self.streams if s.stream is not Stream.COMMAND]
        starts = [int(t[0]) for t in tracks]
        ends = [int(t[-1]) for t in tracks]
        a, b = max(starts), min(ends)
        first, last = self.ep.time_range_ns()
        return a, b, ((a - first) * 1e-9, (last - b) * 1e-9)

    def _times(self, stream: TopicName) -> NDArray[np.int64]:
        tracks: dict[Stream, dict[str, Any]] = {
            Stream.ARM_STATE: self.ep.arms,
            Stream.COMMAND: self.ep.commands,
            Stream.MARKERS: self.ep.markers,
            Stream.CAMERA: self.ep.cameras,
            Stream.OBJECT_POSE: self.ep.objects,
        }
        return tracks[stream.stream][stream.name].time_ns

    def arrays(
        self, q: NDArray[np.int64]
    ) -> tuple[dict[str, NDArray[Any] | ImageSteps], list[str]]:
        out: dict[str, NDArray[Any] | ImageSteps] = {}
        notes: list[str] = []
        interp = self.cfg.align == "interp"
        arms = self._names(Stream.ARM_STATE)
        actions = []
        for arm in arms:
            tr = self.ep.arms[arm]
            t = tr.time_ns
            if interp:
                pos = interpolate(tr.position_m, t, q)
                quat = interpolate_quat(tr.quat_wxyz, t, q)
                wrench = interpolate(tr.wrench_tcp, t, q)
                width = interpolate(tr.gripper_width_m, t, q)
                force = interpolate(tr.gripper_force_n, t, q)
            else:
                i = nearest_index(t, q)
                pos, quat, wrench = tr.position_m[i], tr.quat_wxyz[i], tr.wrench_tcp[i]
                width, force = tr.gripper_width_m[i], tr.gripper_force_n[i]
            out[dataset_key(Key.ROBOT_TCP_POSE, arm)] = pose9(pos, quat)
            out[dataset_key(Key.ROBOT_TCP_WRENCH, arm)] = wrench.astype(np.float32)
            out[dataset_key(Key.ROBOT_GRIPPER_WIDTH, arm)] = width.astype(np.float32).reshape(-1, 1)
            out[dataset_key(Key.ROBOT_GRIPPER_FORCE, arm)] = force.astype(np.float32).reshape(-1, 1)
            tpos, tquat, twidth, note = self._commands(arm, q, pos, quat, width)
            if note:
                notes.append(note)
            target = out[dataset_key(Key.TARGET_TCP_POSE, arm)] = pose9(tpos, tquat)
            width_target = out[dataset_key(Key.TARGET_GRIPPER_WIDTH, arm)] = (
                twidth.astype(np.float32).reshape(-1, 1))
            actions += [target, width_target]
        if actions:
            out[ACTION_KEY] = np.concatenate(actions, axis=1)
        for sensor in self._names(Stream.MARKERS):
            mk = self.ep.markers[sensor]
            i = nearest_index(mk.time_ns, q)
            flow = interpolate(mk.flow_px, mk.time_ns, q) if interp else mk.flow_px[i]
            out[dataset_key(Key.MARKER_OFFSET, sensor)] = flow.astype(np.float32)
            out[dataset_key(Key.MARKER_VALID, sensor)] = mk.valid[i]
            out[dataset_key(Key.MARKER_OFFSET_EMB, sensor)] = (
                self.pcas[sensor].transform(flow).astype(np.float32)
            )
        for name in self._names(Stream.OBJECT_POSE):
            ob = self.ep.objects[name]
            if interp:
                opos = interpolate(ob.position_m, ob.time_ns, q)
                oquat = interpolate_quat(ob.quat_wxyz, ob.time_ns, q)
            else:
                i = nearest_index(ob.time_ns, q)
                opos, oquat = ob.position_m[i], ob.quat_wxyz[i]
            out[dataset_key(Key.OBJECT_POSE, name)] = pose9(opos, oquat)
        h, w = self.cfg.image_size_hw
        for cam in self._names(Stream.CAMERA):
            track = self.ep.cameras[cam]
            out[dataset_key(Key.IMAGE, cam)] = ImageSteps(track, nearest_index(track.time_ns, q),
                                                          (h, w))
        out[TIMESTAMP_KEY] = q.astype(np.float64) * 1e-9
        return out, notes

    def _commands(self, arm: str, q: NDArray[np.int64], pos: Any, quat: Any, width: Any):
        """Latest command at each step; before the first, the measured state (the arm holds)."""
        cmd = self.ep.commands.get(arm)
        tpos, tquat, twidth = pos.copy(), quat.copy(), width.copy()
        if cmd is None or len(cmd.time_ns) == 0:
            return tpos, tquat, twidth, f"{arm}: no commands; action = measured state"
        has_pose = ~np.isnan(cmd.position_m[:, 0]) & cmd.accepted
        has_width = ~np.isnan(cmd.gripper_width_m)
        note = ""
        for mask, fill in ((has_pose, "pose"), (has_width, "width")):
            times = cmd.time_ns[mask]
            if len(times) == 0:
                continue
            j = hold_index(times, q)
            ok = j >= 0
            src = np.flatnonzero(mask)[np.maximum(j, 0)]
            if fill == "pose":
                tpos[ok] = cmd.position_m[src[ok]]
                tquat[ok] = cmd.quat_wxyz[src[ok]]
            else:
                twidth[ok] = cmd.gripper_width_m[src[ok]]
            if not ok.all() and fill == "pose":
                note = (
                    f"{arm}: {int((~ok).sum())} steps before the first command "
                    "hold the measured pose"
                )
        return tpos, tquat, twidth, note


# ---------------------------------------------------------------------------- writing


def _codec(key: str, image_codec: str = "lz4") -> Any:
    import numcodecs

    if is_image_key(key):  # decoded JPEG frames barely compress: favour speed
        return numcodecs.Blosc(
            cname=image_codec,
            clevel=5 if image_codec == "lz4" else 1,
            shuffle=numcodecs.Blosc.NOSHUFFLE,
        )
    return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.BITSHUFFLE)


class _FrameChunks:
    """A zarr-2 array of one chunk per frame, whose chunk files are written directly.

    The zarr v2 storage spec makes a chunk of an array with no filters the compressor's
    output for the chunk's C-order bytes, stored under the key ``"<i>.0.0.0"``. Writing
    those files ourselves avoids ~1 ms of per-chunk overhead in zarr 3's async pipeline;
    the metadata (``.zarray``) still comes from zarr, and the length is set at the end.
    """

    def __init__(
        self,
        group: Any,
        folder: Path,
        key: str,
        frame_shape: tuple[int, ...],
        dtype: Any,
        codec: Any,
    ) -> None:
        self.array = group.create_array(
            key, shape=(0, *frame_shape), chunks=(1, *frame_shape), dtype=dtype, compressors=codec
        )
        self.array.attrs["color"] = "rgb"
        self.folder = folder / key
        self.folder.mkdir(parents=True, exist_ok=True)
        self.codec = codec
        self.suffix = ".0" * len(frame_shape)
        self.length = 0

    def append(self, frames: Any) -> None:
        """Frames (T, H, W, C): an array or an :class:`ImageSteps`."""
        for frame in frames:
            data = self.codec.encode(np.ascontiguousarray(frame))
            (self.folder / f"{self.length}{self.suffix}").write_bytes(data)
            self.length += 1

    def finish(self) -> None:
        self.array.resize((self.length, *self.array.shape[1:]))


class _ZarrOut:
    """Images go to disk per episode (one chunk per frame); the small arrays are kept in
    memory and written once at the end (appending to a compressed chunk rewrites it)."""

    def __init__(self, path: Path, *, image_codec: str = "lz4") -> None:
        import zarr

        self.path = path
        self.image_codec = image_codec
        self.root = zarr.open_group(str(path), mode="w", zarr_format=2)
        self.data = self.root.require_group("data")
        self.images: dict[str, Any] = {}
        self.lowdim: dict[str, list[NDArray[Any]]] = {}
        self.shapes: dict[str, tuple[tuple[int, ...], str]] = {}
        self.ends: list[int] = []
        self.pcas: dict[str, Any] = {}
        """The PCA of each sensor's ``_marker_offset_emb`` (written to ``meta/pca``)."""

    def append(self, arrays: dict[str, Any]) -> None:
        if self.shapes and set(arrays) != set(self.shapes):
            different = sorted(set(self.shapes) ^ set(arrays))
            raise ExportError(f"episode keys differ from the first episode's: {different}")
        n = len(arrays["timestamp"])
        for key, value in arrays.items():
            known = self.shapes.get(key)
            if known is not None and known[0][1:] != value.shape[1:]:
                raise ExportError(
                    f"{key}: shape {value.shape[1:]} differs from earlier episodes' {known[0][1:]}"
                )
            total = (known[0][0] if known else 0) + n
            self.shapes[key] = ((total, *value.shape[1:]), str(value.dtype))
            if is_image_key(key):
                arr = self.images.get(key)
                if arr is None:
                    arr = _FrameChunks(
                        self.data,
                        self.path / "data",
                        key,
                        value.shape[1:],
                        value.dtype,
                        _codec(key, self.image_codec),
                    )
                    self.images[key] = arr
                arr.append(value)
            else:
                self.lowdim.setdefault(key, []).append(value)
        self.ends.append((self.ends[-1] if self.ends else 0) + n)

    def finish(self, attrs: dict[str, Any]) -> None:
        for frames in self.images.values():
            frames.finish()
        for key, parts in self.lowdim.items():
            value = np.concatenate(parts, axis=0)
            rows = max(1, min(len(value), (1 << 22) // max(1, value[0].nbytes)))
            arr = self.data.create_array(
                key,
                shape=value.shape,
                chunks=(rows, *value.shape[1:]),
                dtype=value.dtype,
                compressors=_codec(key),
            )
            arr[...] = value
        meta = self.root.require_group("meta")
        ends = np.asarray(self.ends, dtype=np.int64)
        arr = meta.create_array(
            "episode_ends",
            shape=ends.shape,
            chunks=(max(1, len(ends)),),
            dtype=np.int64,
            compressors=None,
        )
        arr[:] = ends
        # the embedding's own PCA travels with the data, so a policy trained on the
        # embedding applies exactly the same projection to live flow
        for sensor, pca in sorted(self.pcas.items()):
            group = meta.require_group(f"pca/{sensor}")
            group.attrs.update({"profile": pca.sensor, "markers": pca.marker_count})
            for name in ("mean", "components"):
                value = np.asarray(getattr(pca, name), dtype=np.float64)
                group.create_array(name, shape=value.shape, dtype=value.dtype,
                                   compressors=None)[...] = value
        self.root.attrs.update(attrs)


def _pcas(streams: set[TopicName], ep: Episode, cfg: ExportConfig) -> dict[str, Any]:
    from tactar.tactile.pca import load_pca_for

    out = {}
    for s in streams:
        if s.stream is not Stream.MARKERS:
            continue
        sensor = s.name
        info = ep.metadata.get("sensors", {}).get(sensor, {})
        profile = info.get("profile", sensor) if isinstance(info, dict) else sensor
        pca = load_pca_for(profile, search=tuple(cfg.pca_search))
        n = ep.markers[sensor].flow_px.shape[1]
        if pca.marker_count != n:
            raise ExportError(
                f"PCA for {profile} expects {pca.marker_count} markers but sensor {sensor} has {n}"
            )
        out[sensor] = pca
    return out


def _check_writable(out: Path) -> None:
    """Fail before any work when ``out`` cannot be written (a file in the way, no
    permission, a read-only or missing file system)."""
    probe = out.with_name(f".{out.name}.probe-{os.getpid()}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe.mkdir()
        probe.rmdir()
    except OSError as exc:
        blocker = next((p for p in out.parents if p.exists()), None)
        reason = (f"{blocker} is a file, not a folder" if blocker is not None
                  and not blocker.is_dir() else exc.strerror or str(exc))
        raise ExportError(
            f"cannot write the dataset to {out}: {reason}; choose another --out"
        ) from exc


def export_zarr(
    source: str | Path | Sequence[str | Path],
    output: str | Path,
    config: ExportConfig | None = None,
) -> ExportReport:
    """Export episodes (a folder, a file, or a list of files) to ``output`` (a ``.zarr``).

    Unfinished files are salvaged up to their last complete chunk. The zarr is built in
    a temporary folder beside ``output`` and moved into place only when complete; an
    existing ``output`` is an error unless ``config.overwrite``.
    """
    cfg = config or ExportConfig()
    out = Path(output)
    t_start = time.perf_counter()
    if isinstance(source, str | Path):
        paths = find_episodes(source)
        where = str(source)
    else:
        paths = [Path(p) for p in source]
        where = ", ".join(map(str, paths))
    if not paths:
        raise ExportError(f"no episodes (*.mcap) in {where}")
    paths = select(paths, cfg.episodes)
    if out.exists() and not cfg.overwrite:
        raise ExportError(f"{out} exists; choose another --out or pass --overwrite")
    if any(out.resolve() == p.resolve() for p in paths):
        raise ExportError("the output must not be one of the episodes")
    _check_writable(out)
    report = ExportReport(output=out)

    def skip(path: Path, reason: str) -> None:
        if not cfg.skip_bad:
            raise ExportError(f"{path.name}: {reason} (pass --skip-bad to skip such episodes)")
        report.skipped.append(
            EpisodeReport(str(path), "?", "?", 0, 0.0, 0.0, (0.0, 0.0), [], False, reason)
        )

    streams_by: dict[Path, set[TopicName]] = {}
    for p in paths:
        try:
            streams_by[p] = episode_streams(p)
        except BadRecordingError as exc:
            skip(p, str(exc))
    if not streams_by:
        raise ExportError("no readable episodes to export")
    required = set().union(*streams_by.values())
    if not any(s.stream is Stream.ARM_STATE for s in required):
        raise ExportError("the episodes have no arm state stream (/arm/<arm>/state)")
    good = []
    for p, streams in streams_by.items():
        missing = sorted(describe_stream(s) for s in required - streams)
        if missing:
            skip(p, f"missing stream(s) {', '.join(missing)} that other episodes have")
        else:
            good.append(p)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    from tqdm import tqdm

    try:
        zout = _ZarrOut(tmp, image_codec=cfg.image_codec)
        for p in tqdm(good, desc="export", unit="episode", disable=not cfg.progress):
            try:
                ep = load_episode(p, images=any(s.stream is Stream.CAMERA for s in required))
            except BadRecordingError as exc:
                skip(p, str(exc))
                continue
            if cfg.labels is not None and ep.label not in cfg.labels:
                continue
            if cfg.interventions_only:
                for span in intervention_spans(ep, context_s=cfg.context_s):
                    rep = _export_one(ep, required, cfg, zout, span=span)
                    if rep.steps > 0:
                        report.episodes.append(rep)
                        report.recorded_s += rep.duration_s
                continue
            rep = _export_one(ep, required, cfg, zout)
            if rep.steps == 0:
                skip(p, rep.note)
                continue
            report.episodes.append(rep)
            report.recorded_s += rep.duration_s
        if not report.episodes:
            raise ExportError(
                "no episode was exported"
                + (f" (labels {list(cfg.labels)} matched none)" if cfg.labels else "")
                + (" (no interventions: take an arm over from `tactar serve --policy` with "
                   "the grip)" if cfg.interventions_only else "")
            )
        report.keys = dict(zout.shapes)
        zout.finish(_attrs(report, cfg))
        _move_into_place(tmp, out, overwrite=cfg.overwrite)
    except OSError as exc:  # disk full, folder removed while writing
        raise ExportError(f"could not write {out}: {exc.strerror or exc}") from exc
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report.seconds = time.perf_counter() - t_start
    return report


def intervention_spans(ep: Episode, *, context_s: float = 1.0) -> list[tuple[int, int]]:
    """(start, end) ns of each operator takeover of a policy in ``ep``, ``context_s``
    earlier at the start; a takeover the episode ends in runs to its end."""
    first, last = ep.time_range_ns()
    spans, open_at = [], None
    for t, name, _ in ep.events:
        if name == "intervention_start" and open_at is None:
            open_at = t
        elif name == "intervention_end" and open_at is not None:
            spans.append((open_at, t))
            open_at = None
    if open_at is not None:
        spans.append((open_at, last))
    ctx = round(context_s * 1e9)
    return [(max(first, a - ctx), b) for a, b in spans if b > a]


def _export_one(ep: Episode, streams: set[TopicName], cfg: ExportConfig,
                zout: _ZarrOut, *, span: tuple[int, int] | None = None) -> EpisodeReport:
    pcas = _pcas(streams, ep, cfg)
    for sensor, pca in pcas.items():
        zout.pcas.setdefault(sensor, pca)
    res = _EpisodeArrays(ep, streams, cfg, pcas)
    a, b, trimmed = res.window()
    if span is not None:  # one intervention (with its context) of the episode
        a, b = max(a, span[0]), min(b, span[1])
    q = timeline_ns(a, b, cfg.rate_hz)
    base: dict[str, Any] = dict(source=str(ep.path), task=ep.task, label=ep.label,
                                salvaged=not ep.complete)
    if len(q) < 2:
        return EpisodeReport(
            **base,
            steps=0,
            start_s=0.0,
            duration_s=0.0,
            trimmed_s=trimmed,
            gaps=[],
            note="shorter than two timeline steps where all streams overlap",
        )
    arrays, notes = res.arrays(q)
    zout.append(arrays)
    gaps = [
        asdict(stream_gaps(describe_stream(s), res._times(s), q, gap_factor=cfg.gap_factor))
        for s in sorted(streams, key=describe_stream)
        if s.stream is not Stream.COMMAND
    ]
    if not ep.complete:
        notes.append(f"salvaged up to the last complete chunk ({ep.salvage_error})")
    return EpisodeReport(
        **base,
        steps=len(q),
        start_s=a * 1e-9,
        duration_s=float(q[-1] - q[0]) * 1e-9,
        trimmed_s=trimmed,
        gaps=gaps,
        note="; ".join(notes),
    )


def _attrs(report: ExportReport, cfg: ExportConfig) -> dict[str, Any]:
    import tactar

    return {
        "format": FORMAT,
        "tactar_version": tactar.__version__,
        "rate_hz": cfg.rate_hz,
        "align": cfg.align,
        "image_size_hw": list(cfg.image_size_hw),
        "episodes": json.loads(json.dumps([asdict(e) for e in report.episodes], default=str)),
        "skipped": [{"source": e.source, "reason": e.note} for e in report.skipped],
    }


def _move_into_place(tmp: Path, out: Path, *, overwrite: bool) -> None:
    if out.exists():
        if not overwrite:
            raise ExportError(f"{out} appeared during the export; not replaced")
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        if old.is_dir():
            shutil.rmtree(old)
        else:
            old.unlink()
    else:
        os.replace(tmp, out)
