"""The episode recorder: typed writes from any thread, one writer thread, one MCAP per episode.

Producers (robot loop, tactile pipelines, cameras, the teleop server) call the ``write_*``
methods; each call only puts a small item on a bounded queue and returns (a full queue
drops the item and counts it, it never blocks). The writer thread turns items into JSON
messages and writes them to the episode's MCAP file, closing a chunk at least every
``chunk_s`` seconds, so a killed process loses at most that much.
"""

from __future__ import annotations

import atexit
import contextlib
import datetime as _dt
import logging
import platform
import re
import shutil
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np

from tactar.camera import Frame
from tactar.geometry import Transform
from tactar.record._encode import MessageEncoder
from tactar.record._errors import RecordingError
from tactar.record._file import EPISODE_META, EpisodeFile, unique_path
from tactar.record._queue import DropQueue
from tactar.robot import ArmState
from tactar.schema import FORMAT, Stream, stream_name, topic
from tactar.tactile import ArrowField, MarkerFrame

log = logging.getLogger("tactar.record")

Label = Literal["success", "failure", "unknown"]
LABELS: tuple[str, ...] = ("success", "failure", "unknown")
DISCARDED_DIR = "discarded"


@dataclass(frozen=True)
class SensorInfo:
    """A tactile sensor as the recorder describes it in the episode metadata.

    Attributes:
        profile: sensor profile name (``gelsight-mini``); also used to draw arrows when the
            caller passes none.
        arm: the arm whose TCP frame the sensor is mounted in.
    """

    profile: str
    arm: str = "main"


@dataclass(frozen=True)
class RecorderConfig:
    """Settings of a :class:`Recorder`.

    Attributes:
        out_dir: folder of the episode files (created).
        task: task name used when ``start_episode`` gets none.
        sensors: tactile sensor name -> :class:`SensorInfo`; names are kept in their
            recorded spelling (:func:`tactar.schema.stream_name`: ``main/gelsight-mini``
            is ``main_gelsight_mini`` in topics, metadata and datasets).
        cameras: camera names expected (metadata only; any camera may be written).
        chunk_s: the longest a chunk stays open (the most a crash loses), seconds.
        chunk_max_bytes: a chunk is also closed when it grows past this.
        queue_max_items / queue_max_bytes: bounds of the hand-off queue; beyond them
            writes are dropped and counted.
        fsync: fsync after every chunk (survives power loss, not only a killed process).
        jpeg_quality: quality for images passed raw (pre-encoded JPEG is stored as is).
        compression: chunk compression, "zstd", "lz4" or "none".
        display_rate_hz: the most often the Foxglove display copies of a pose stream
            (``/arm/<arm>/tcp``, ``/arm/<arm>/target``, ``/controller/<hand>/pose``) are
            written; the data channels keep every sample.
        overflow: "drop" (live sources: never block a producer, count the drops) or
            "wait" (offline producers like the simulator: wait for the writer).
        metadata: what every episode's metadata says besides its own (the server: the
            source, and a simulated task's seed and variation so playback can rebuild it).
    """

    out_dir: Path = Path("recordings")
    task: str = "teleop"
    sensors: Mapping[str, SensorInfo] = field(default_factory=dict)
    cameras: Sequence[str] = ()
    chunk_s: float = 0.5
    chunk_max_bytes: int = 4 << 20
    queue_max_items: int = 20_000
    queue_max_bytes: int = 256 << 20
    fsync: bool = True
    jpeg_quality: int = 90
    compression: str = "zstd"
    display_rate_hz: float = 30.0
    overflow: Literal["drop", "wait"] = "drop"
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0.01 <= self.chunk_s <= 1.0:
            raise ValueError(
                f"chunk_s must be in [0.01, 1] s (a crash loses up to it), got {self.chunk_s}"
            )
        if self.compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be zstd, lz4 or none, got {self.compression!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        object.__setattr__(self, "sensors",
                           {stream_name(k): v for k, v in self.sensors.items()})
        object.__setattr__(self, "cameras", tuple(stream_name(c) for c in self.cameras))


@dataclass(frozen=True)
class EpisodeInfo:
    """What a stopped episode wrote.

    Attributes:
        path: the finished ``.mcap`` file.
        task: task name.
        label: success label given at the stop.
        duration_s: last minus first message capture time.
        messages: message count per topic.
        dropped: writes dropped per topic (queue full); 0 in a healthy recording.
        bytes: file size.
    """

    path: Path
    task: str
    label: str
    duration_s: float
    messages: dict[str, int]
    dropped: dict[str, int]
    bytes: int

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


@dataclass
class RecorderStats:
    """Counters since the recorder opened.

    Attributes:
        written: messages written.
        dropped: writes dropped per topic.
        queue_high_water: most items ever waiting.
        writer_cpu_s: CPU time of the writer thread.
        episodes_saved: finished episodes.
    """

    written: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    queue_high_water: int = 0
    writer_cpu_s: float = 0.0
    episodes_saved: int = 0


def _slug(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "-", text.strip()).strip("-.")
    return s or "episode"


def software_versions() -> dict[str, str]:
    import mcap

    import tactar

    return {
        "tactar": tactar.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "mcap": getattr(mcap, "__version__", "?"),
    }


class _Episode:
    """State shared between the caller side and the writer thread for one episode."""

    def __init__(self, file: EpisodeFile, task: str, start_ns: int) -> None:
        self.file = file
        self.task = task
        self.start_ns = start_ns
        self.started_mono = time.monotonic()
        self.error: str | None = None
        self.dropped: Counter[str] = Counter()
        self.done = threading.Event()
        self.info: EpisodeInfo | None = None


class Recorder:
    """Writes episodes to MCAP files; a context-managed resource.

    Example::

        with Recorder(RecorderConfig(out_dir="recordings", task="wipe")) as rec:
            rec.start_episode()
            rec.write_arm_state("main", robot.get_state("main"))
            rec.write_command("main", T_world_target, gripper_width_m=0.02, time_ns=t)
            rec.write_marker_frame("left", marker_frame)
            rec.write_image("wrist", frame)
            info = rec.stop_episode("success")

    All ``write_*`` methods are thread-safe, return immediately and are no-ops while no
    episode is open. ``time_ns`` values are capture times on the recording clock
    (``clock``: ``time.monotonic_ns`` live, simulated time in the simulator).

    Args:
        config: settings (default :class:`RecorderConfig`).
        clock: the recording clock, int ns.
    """

    def __init__(
        self,
        config: RecorderConfig | None = None,
        *,
        clock: Callable[[], int] = time.monotonic_ns,
        clock_name: str = "monotonic",
    ) -> None:
        self.config = config or RecorderConfig()
        self._clock = clock
        self._clock_name = clock_name
        self._queue = DropQueue(
            max_items=self.config.queue_max_items, max_bytes=self.config.queue_max_bytes
        )
        self._lock = threading.Lock()
        self._episode: _Episode | None = None
        self._active = False
        self._thread: threading.Thread | None = None
        self._closed = False
        self._saved: list[Path] = []
        self._stats = RecorderStats()
        self._encoder = MessageEncoder(self.config)

    # ------------------------------------------------------------------ lifetime
    def open(self) -> Recorder:
        if self._closed:
            raise RecordingError("this recorder was closed; make a new one")
        if self._thread is None:
            try:
                self.config.out_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RecordingError(
                    f"cannot create an episode in {self.config.out_dir}: {exc}"
                ) from exc
            self._thread = threading.Thread(target=self._run, name="tactar-recorder", daemon=True)
            self._thread.start()
            atexit.register(self.close)  # an interpreter exit still finalises the episode
        return self

    def close(self) -> None:
        """Stop (and finalise) an open episode, then end the writer thread. Idempotent."""
        if self._closed:
            return
        if self._episode is not None:
            try:
                self.stop_episode()
            except RecordingError as exc:
                log.error("episode not finalised at close: %s", exc)
        if self._thread is not None:
            self._queue.put(("close", None), key="control", force=True)
            self._thread.join(timeout=30.0)
            self._thread = None
            atexit.unregister(self.close)
        self._closed = True

    def __enter__(self) -> Recorder:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ episodes
    @property
    def recording(self) -> bool:
        return self._active

    @property
    def current_path(self) -> Path | None:
        ep = self._episode
        return None if ep is None else ep.file.path

    @property
    def saved(self) -> tuple[Path, ...]:
        """Files finished by this recorder, oldest first (discarded ones removed)."""
        return tuple(self._saved)

    def start_episode(
        self, task: str | None = None, metadata: Mapping[str, Any] | None = None
    ) -> Path:
        """Open a new episode file and start accepting writes; returns its ``.part`` path.

        ``metadata`` (JSON-able values) goes into the file's ``tactar.episode`` record next
        to the task, sensors, cameras, software versions and clock; use keys such as
        ``notes``, ``operator``, ``calibration``. Starting while recording is an error.
        """
        if self._thread is None:
            self.open()
        with self._lock:
            if self._episode is not None:
                raise RecordingError("an episode is already recording; stop or discard it first")
            task = task or self.config.task
            start_ns = int(self._clock())
            now = _dt.datetime.now(_dt.UTC)
            name = f"{now.strftime('%Y%m%d-%H%M%S')}_{_slug(task)}.mcap"
            final = unique_path(self.config.out_dir / name)
            try:
                self.config.out_dir.mkdir(parents=True, exist_ok=True)
                file = EpisodeFile(
                    final,
                    compression=self.config.compression,
                    chunk_max_bytes=self.config.chunk_max_bytes,
                    fsync=self.config.fsync,
                )
                file.add_metadata(
                    EPISODE_META, self._episode_metadata(task, start_ns, now, metadata)
                )
            except OSError as exc:
                raise RecordingError(
                    f"cannot create an episode in {self.config.out_dir}: {exc}"
                ) from exc
            ep = _Episode(file, task, start_ns)
            self._queue.take_dropped()
            self._queue.put(("start", ep), key="control", force=True)
            self._episode = ep
            self._active = True
            log.info("recording %s", file.path)
            return file.path

    def stop_episode(
        self,
        label: str | None = None,
        *,
        score: float | None = None,
        notes: str | None = None,
        timeout_s: float = 30.0,
    ) -> EpisodeInfo | None:
        """Finalise the open episode (everything queued before this call is written).

        ``label`` is "success", "failure" or "unknown" (None = "unknown"); ``score`` an
        optional task score in [0, 1]. Returns None when no episode is open.
        """
        label = label or "unknown"
        if label not in LABELS:
            raise ValueError(f"label must be one of {', '.join(LABELS)}, got {label!r}")
        with self._lock:
            ep = self._episode
            if ep is None:
                return None
            self._active = False
            end = {"label": label, "stop_time_ns": int(self._clock())}
            if score is not None:
                end["score"] = float(score)
            if notes:
                end["notes"] = notes
            self._queue.put(("stop", (ep, end)), key="control", force=True)
            self._episode = None
        if not ep.done.wait(timeout_s):
            raise RecordingError(f"the writer did not finish {ep.file.path} within {timeout_s} s")
        if ep.error is not None or ep.info is None:
            raise RecordingError(f"episode {ep.file.path} failed: {ep.error}")
        self._saved.append(ep.info.path)
        self._stats.episodes_saved += 1
        return ep.info

    def discard_episode(self, *, timeout_s: float = 30.0) -> Path | None:
        """Throw away the open episode (its file is deleted); when idle, move the last
        episode saved by this recorder to ``<out_dir>/discarded/``. Returns the path
        deleted or moved, None when there was nothing to discard."""
        with self._lock:
            ep = self._episode
            if ep is not None:
                self._active = False
                self._queue.put(("discard", ep), key="control", force=True)
                self._episode = None
        if ep is not None:
            ep.done.wait(timeout_s)
            return ep.file.path
        if not self._saved:
            return None
        last = self._saved.pop()
        self._stats.episodes_saved -= 1
        target_dir = last.parent / DISCARDED_DIR
        target_dir.mkdir(exist_ok=True)
        target = unique_path(target_dir / last.name)
        shutil.move(str(last), target)
        return target

    def status(self) -> dict[str, object]:
        """The server's recording status: state, episode, elapsed_s, saved, recorder."""
        ep = self._episode
        return {
            "state": "recording" if ep is not None else "idle",
            "episode": len(self._saved),
            "elapsed_s": time.monotonic() - ep.started_mono if ep is not None else 0.0,
            "saved": len(self._saved),
            "recorder": "mcap",
            "path": str(ep.file.path) if ep is not None else "",
            "dropped": sum(self._queue.dropped.values()),
        }

    def stats(self) -> RecorderStats:
        s = self._stats
        s.queue_high_water = self._queue.high_water_items
        return RecorderStats(
            written=s.written,
            dropped=dict(s.dropped),
            queue_high_water=s.queue_high_water,
            writer_cpu_s=s.writer_cpu_s,
            episodes_saved=s.episodes_saved,
        )

    # ------------------------------------------------------------------ writes
    def _put(self, stream: Stream, name: str, payload: tuple[Any, ...],
             nbytes: int = 256) -> None:
        if self._active:
            name = stream_name(name) if name else name
            self._queue.put(
                (stream, (name, payload, int(self._clock()))),
                key=topic(stream, name),
                nbytes=nbytes,
                wait=self.config.overflow == "wait",
            )

    def write_arm_state(self, arm: str, state: ArmState) -> None:
        """Measured TCP pose, wrench, gripper and accepted target of one arm."""
        self._put(Stream.ARM_STATE, arm, (state,))

    def write_command(
        self,
        arm: str,
        T_world_target: Transform | None,
        gripper_width_m: float | None = None,
        time_ns: int | None = None,
        *,
        gripper_max_force_n: float | None = None,
        accepted: bool = True,
        source: str = "teleop",
    ) -> None:
        """The commanded TCP target (robot world frame) and gripper width target.

        Record what was *sent* (teleop mapping output, expert or policy action), with
        ``accepted=False`` when the robot rejected it. ``T_world_target=None`` means only
        the gripper was commanded; ``gripper_width_m=None`` means the gripper target did
        not change. ``time_ns`` defaults to now on the recording clock.
        """
        t = int(self._clock()) if time_ns is None else int(time_ns)
        self._put(Stream.COMMAND, arm,
                  (t, T_world_target, gripper_width_m, gripper_max_force_n, accepted, source))

    def write_marker_frame(
        self, sensor: str, frame: MarkerFrame, arrows: ArrowField | None = None
    ) -> None:
        """Tracked markers of a tactile frame, and the arrow field for display.

        Without ``arrows`` they are computed from the sensor's profile when the sensor is
        in ``config.sensors``; otherwise no arrow message is written.
        """
        n = frame.marker_count
        self._put(Stream.MARKERS, sensor, (frame, arrows), nbytes=64 * n + 256)

    def write_image(
        self,
        camera: str,
        frame: Frame | None = None,
        *,
        jpeg: bytes | None = None,
        time_ns: int | None = None,
        tactile: bool = False,
    ) -> None:
        """A camera image: a raw :class:`Frame` (JPEG-encoded on the writer thread) or
        already encoded ``jpeg`` bytes with their capture ``time_ns``.

        ``tactile=True`` files it under the tactile sensor ``camera`` (``/tactile/<name>/image``).
        """
        t: int | None
        if jpeg is None:
            if frame is None:
                raise ValueError("write_image needs a frame or jpeg bytes")
            image, nbytes = frame.image, int(frame.image.nbytes)
            t = frame.time_ns if time_ns is None else time_ns
        else:
            image, nbytes = None, len(jpeg)
            t = time_ns if time_ns is not None else (frame.time_ns if frame is not None else None)
            if t is None:
                raise ValueError("jpeg bytes need their capture time_ns")
        stream = Stream.TACTILE_IMAGE if tactile else Stream.CAMERA
        self._put(stream, camera, (int(t), jpeg, image), nbytes=nbytes)

    def write_joint_state(
        self, arm: str, names: Sequence[str], position: Sequence[float], time_ns: int
    ) -> None:
        """Joint positions of one arm (rad / m), named as in its robot model; for drawing
        the robot bodies in the preview."""
        self._put(Stream.JOINTS, arm, (int(time_ns), tuple(names), tuple(map(float, position))))

    def write_controller(
        self,
        hand: str,
        T_world_controller: Transform,
        *,
        time_ns: int | None = None,
        trigger: float = 0.0,
        squeeze: float = 0.0,
        buttons: Sequence[int | bool] = (),
        engaged: bool = False,
    ) -> None:
        """A headset controller pose (already in the robot world frame) and its inputs."""
        t = int(self._clock()) if time_ns is None else int(time_ns)
        self._put(Stream.CONTROLLER_INPUT, hand,
                  (t, T_world_controller, float(trigger), float(squeeze), tuple(buttons), engaged))

    def write_object_pose(self, name: str, T_world_object: Transform, time_ns: int) -> None:
        """A task object's pose (robot world frame), e.g. from a motion-capture tracker."""
        self._put(Stream.OBJECT_POSE, name, (int(time_ns), T_world_object))

    def write_event(
        self, name: str, detail: Mapping[str, Any] | None = None, *, time_ns: int | None = None
    ) -> None:
        """A discrete event (perturbation, clutch, safety stop) on ``/events``."""
        t = int(self._clock()) if time_ns is None else int(time_ns)
        self._put(Stream.EVENTS, "", (t, name, dict(detail or {})))

    # ------------------------------------------------------------------ metadata
    def _episode_metadata(
        self, task: str, start_ns: int, now: _dt.datetime, extra: Mapping[str, Any] | None
    ) -> dict[str, Any]:
        meta: dict[str, Any] = {
            "format": FORMAT,
            "task": task,
            "start_time_ns": str(start_ns),
            "clock": self._clock_name,
            "started_utc": now.isoformat(timespec="milliseconds"),
            "wall_time_at_start_ns": str(time.time_ns()),
            "software": software_versions(),
            "sensors": {
                k: {"profile": v.profile, "arm": v.arm} for k, v in self.config.sensors.items()
            },
            "cameras": list(self.config.cameras),
            "host": platform.node(),
        }
        for k, v in {**self.config.metadata, **(extra or {})}.items():
            if k in ("format", "start_time_ns"):
                raise ValueError(f"metadata key {k!r} is reserved")
            meta[k] = v
        return meta

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        ep: _Episode | None = None
        cpu0 = time.thread_time()
        while True:
            item = self._queue.get(timeout_s=self.config.chunk_s / 2)
            try:
                if item is not None:
                    kind, payload = item
                    if kind == "close":
                        break
                    if kind == "start":
                        ep = payload
                    elif kind == "stop":
                        stopping, end = payload
                        self._finish(stopping, end)
                        ep = None
                    elif kind == "discard":
                        payload.file.abort(delete=True)
                        payload.done.set()
                        ep = None
                    elif ep is not None and ep.error is None:
                        self._stats.written += self._encoder.write(ep.file, kind, payload)
                if ep is not None and ep.error is None:
                    ep.file.maybe_flush(self.config.chunk_s)
            except Exception as exc:  # a broken disk must not kill the thread
                log.exception("recorder writer failed")
                if ep is not None and ep.error is None:
                    ep.error = f"{type(exc).__name__}: {exc}"
                    with contextlib.suppress(OSError):
                        ep.file.abort(delete=False)
                if item is not None and item[0] == "stop":
                    item[1][0].error = item[1][0].error or str(exc)
                    item[1][0].done.set()
                    ep = None
            self._stats.writer_cpu_s = time.thread_time() - cpu0
        self._stats.writer_cpu_s = time.thread_time() - cpu0

    def _finish(self, ep: _Episode, end: dict[str, Any]) -> None:
        if ep.error is not None:
            ep.done.set()
            return
        dropped = self._queue.take_dropped()
        for k, v in dropped.items():
            self._stats.dropped[k] = self._stats.dropped.get(k, 0) + v
        f = ep.file
        duration = 0.0 if f.first_ns is None else (f.last_ns - f.first_ns) * 1e-9  # type: ignore[operator]
        end = {
            **end,
            "duration_s": round(duration, 6),
            "first_time_ns": str(f.first_ns or 0),
            "last_time_ns": str(f.last_ns or 0),
            "messages": dict(f.counts),
            "dropped": dropped,
            "repaired": "false",
        }
        path = f.finish(end)
        ep.info = EpisodeInfo(
            path=path,
            task=ep.task,
            label=str(end["label"]),
            duration_s=duration,
            messages=dict(f.counts),
            dropped=dropped,
            bytes=path.stat().st_size,
        )
        if dropped:
            log.warning(
                "episode %s dropped %d writes: %s", path.name, sum(dropped.values()), dropped
            )
        ep.done.set()
