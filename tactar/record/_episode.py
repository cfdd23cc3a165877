"""An episode file decoded into time-sorted numpy tracks (what export, show and preview use)."""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tactar.record._errors import BadRecordingError
from tactar.record._mcapio import ReadResult, episode_metadata, iter_messages
from tactar.schema import (
    ArmStateMessage,
    ArmTrack,
    CommandMessage,
    CommandTrack,
    ControllerMessage,
    ControllerTrack,
    EventMessage,
    ImageTrack,
    JointStateMessage,
    JointTrack,
    MarkerMessage,
    MarkerTrack,
    ObjectPoseMessage,
    ObjectTrack,
    Stream,
    parse_topic,
)

_DECODERS = {
    Stream.ARM_STATE: ("arms", ArmStateMessage.decode),
    Stream.COMMAND: ("commands", CommandMessage.decode),
    Stream.MARKERS: ("markers", MarkerMessage.decode),
    Stream.JOINTS: ("joints", JointStateMessage.decode),
    Stream.CONTROLLER_INPUT: ("controllers", ControllerMessage.decode),
    Stream.OBJECT_POSE: ("objects", ObjectPoseMessage.decode),
}


@dataclass
class Episode:
    """A decoded episode file.

    Attributes:
        path: the file read.
        metadata: the ``tactar.episode`` record (task, sensors, software, ...).
        end: the ``tactar.episode_end`` record (label, score, drops), None when the
            episode was cut short and not repaired.
        complete: the file was finalised (or repaired into a finalised file).
        salvage_error: where reading of an unfinished file stopped.
        arms, commands, markers, cameras, tactile_images, controllers, joints, objects:
            tracks by name.
        events: (time_ns, name, detail) in time order.
        counts: messages per topic.
    """

    path: Path
    metadata: dict[str, Any]
    end: dict[str, Any] | None
    complete: bool
    salvage_error: str | None = None
    arms: dict[str, ArmTrack] = field(default_factory=dict)
    commands: dict[str, CommandTrack] = field(default_factory=dict)
    markers: dict[str, MarkerTrack] = field(default_factory=dict)
    cameras: dict[str, ImageTrack] = field(default_factory=dict)
    tactile_images: dict[str, ImageTrack] = field(default_factory=dict)
    controllers: dict[str, ControllerTrack] = field(default_factory=dict)
    joints: dict[str, JointTrack] = field(default_factory=dict)
    objects: dict[str, ObjectTrack] = field(default_factory=dict)
    events: list[tuple[int, str, dict[str, Any]]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def task(self) -> str:
        return str(self.metadata.get("task", "?"))

    @property
    def label(self) -> str:
        if self.end is None:
            return "unfinished"
        return str(self.end.get("label", "unknown"))

    @property
    def repaired(self) -> bool:
        return bool(self.end and str(self.end.get("repaired", "false")).lower() == "true")

    def time_range_ns(self) -> tuple[int, int]:
        """(first, last) capture time over every stream."""
        times = [
            t.time_ns
            for d in (self.arms, self.commands, self.markers, self.cameras)
            for t in d.values()
            if len(t.time_ns)
        ]
        if not times:
            return 0, 0
        return min(int(t[0]) for t in times), max(int(t[-1]) for t in times)

    @property
    def duration_s(self) -> float:
        a, b = self.time_range_ns()
        return (b - a) * 1e-9

    @property
    def sensors(self) -> list[str]:
        return sorted(self.markers)


def load_episode(
    path: str | Path,
    *,
    images: bool = True,
    tactile_images: bool = False,
    salvage: bool = True,
) -> Episode:
    """Decode an episode file (finished, or unfinished and salvaged up to its last chunk).

    ``images=False`` skips camera images; ``tactile_images`` loads tactile images too.
    Raises :class:`BadRecordingError` for a file that is not a tactar MCAP episode.
    """
    path = Path(path)

    def wanted(topic: str) -> bool:
        parsed = parse_topic(topic)
        if parsed is None or parsed.stream.display:
            return False
        if parsed.stream is Stream.CAMERA:
            return images
        if parsed.stream is Stream.TACTILE_IMAGE:
            return tactile_images
        return True

    result = ReadResult()
    raw: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    counts: dict[str, int] = defaultdict(int)
    for m in iter_messages(path, result, topic_filter=wanted, salvage=salvage):
        raw[m.topic].append((m.log_time, m.data))
        counts[m.topic] += 1
    meta, end = episode_metadata(result)
    ep = Episode(
        path=path,
        metadata=meta,
        end=end,
        complete=result.complete,
        salvage_error=result.error,
        counts=dict(counts),
    )
    for topic, items in raw.items():
        parsed = parse_topic(topic)
        assert parsed is not None  # wanted() kept only topics it parses
        stream, name = parsed.stream, parsed.name
        if stream in (Stream.CAMERA, Stream.TACTILE_IMAGE):
            items.sort(key=lambda x: x[0])
            track = ImageTrack(np.asarray([x[0] for x in items], dtype=np.int64),
                               tuple(x[1] for x in items))
            (ep.cameras if stream is Stream.CAMERA else ep.tactile_images)[name] = track
            continue
        decoded = [json.loads(x[1]) for x in items]
        try:
            if stream is Stream.EVENTS:
                ep.events = EventMessage.decode(decoded)
            elif stream in _DECODERS:
                attr, decode = _DECODERS[stream]
                getattr(ep, attr)[name] = decode(decoded)
        except (KeyError, TypeError, ValueError) as exc:
            raise BadRecordingError(f"{path}: {topic}: {exc}") from exc
    return ep


def episode_marker_flows(path: str | Path, profile: str, marker_count: int) -> list[Any]:
    """Every valid frame's marker flow, (T, N, 2) per sensor of ``profile``, in one episode
    (for fitting a sensor's PCA from recordings)."""
    episode = load_episode(path, images=False)
    sensors = episode.metadata.get("sensors", {})
    flows = [
        track.flow_px[track.frame_valid].astype(np.float64)
        for name, track in episode.markers.items()
        if sensors.get(name, {}).get("profile", profile) == profile
        and track.flow_px.shape[1] == marker_count
    ]
    if not flows:
        raise BadRecordingError(f"{path}: no {profile} marker stream in this recording")
    return flows
