"""An episode file decoded into time-sorted numpy tracks (what export, show and preview use)."""

from __future__ import annotations

import base64
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tactar.record._errors import BadRecordingError
from tactar.record._mcapio import ReadResult, episode_metadata, iter_messages

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class ArmTrack:
    """Measured state of one arm, (T, ...) sorted by ``time_ns``.

    Attributes:
        time_ns: (T,) capture times.
        position_m: (T, 3) TCP position, robot world frame.
        quat_wxyz: (T, 4) TCP orientation (world <- tcp).
        wrench_tcp: (T, 6) force (N) and torque (N m) on the TCP in the TCP frame.
        gripper_width_m, gripper_force_n: (T,).
        holding: (T,) bool.
    """

    time_ns: I64
    position_m: F64
    quat_wxyz: F64
    wrench_tcp: F64
    gripper_width_m: F64
    gripper_force_n: F64
    holding: NDArray[np.bool_]


@dataclass(frozen=True)
class CommandTrack:
    """Commands sent to one arm, sorted by ``time_ns``; NaN where a field was not set.

    Attributes:
        time_ns: (T,).
        position_m: (T, 3) TCP target, robot world frame (NaN rows: gripper-only command).
        quat_wxyz: (T, 4).
        gripper_width_m: (T,) width target (NaN: unchanged).
        accepted: (T,) bool.
    """

    time_ns: I64
    position_m: F64
    quat_wxyz: F64
    gripper_width_m: F64
    accepted: NDArray[np.bool_]


@dataclass(frozen=True)
class MarkerTrack:
    """Tracked markers of one tactile sensor.

    Attributes:
        time_ns: (T,) image capture times.
        index: (T,) frame numbers of the sensor.
        flow_px: (T, N, 2) raw marker flow, pixel (x, y).
        reference_px: (N, 2) reference positions of the first frame.
        valid, inferred: (T, N) bool.
        frame_valid: (T,) bool.
        image_size: (width, height) of the working image.
    """

    time_ns: I64
    index: I64
    flow_px: NDArray[np.float32]
    reference_px: F64
    valid: NDArray[np.bool_]
    inferred: NDArray[np.bool_]
    frame_valid: NDArray[np.bool_]
    image_size: tuple[int, int]


@dataclass(frozen=True)
class ImageTrack:
    """JPEG images of one camera; decoded on demand.

    Attributes:
        time_ns: (T,) capture times.
        messages: the T CompressedImage messages (JSON bytes), in time order.
    """

    time_ns: I64
    messages: tuple[bytes, ...]

    def __len__(self) -> int:
        return len(self.messages)

    def jpeg(self, i: int) -> bytes:
        return base64.b64decode(json.loads(self.messages[i])["data"])

    def decode(self, i: int, *, size_hw: tuple[int, int] | None = None) -> NDArray[np.uint8]:
        """Image ``i`` as BGR uint8 (H, W, 3), resized to ``size_hw`` (H, W) if given.

        Decodes at 1/2, 1/4 or 1/8 scale when that is still at least the target size.
        """
        import cv2

        buf = np.frombuffer(self.jpeg(i), dtype=np.uint8)
        flag = cv2.IMREAD_COLOR
        if size_hw is not None:
            h0, w0 = _jpeg_size(buf)
            for factor, reduced in (
                (8, cv2.IMREAD_REDUCED_COLOR_8),
                (4, cv2.IMREAD_REDUCED_COLOR_4),
                (2, cv2.IMREAD_REDUCED_COLOR_2),
            ):
                if h0 // factor >= size_hw[0] and w0 // factor >= size_hw[1]:
                    flag = reduced
                    break
        img = cv2.imdecode(buf, flag)
        if img is None:
            raise BadRecordingError(f"image {i} is not a decodable JPEG")
        if size_hw is not None and img.shape[:2] != tuple(size_hw):
            img = cv2.resize(img, (size_hw[1], size_hw[0]), interpolation=cv2.INTER_AREA)
        return img


def _jpeg_size(buf: NDArray[np.uint8]) -> tuple[int, int]:
    """(height, width) from the JPEG SOF marker, without decoding."""
    data = buf.tobytes()
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
            return int.from_bytes(data[i + 5 : i + 7], "big"), int.from_bytes(
                data[i + 7 : i + 9], "big"
            )
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        i += 2 + length
    return 0, 0


@dataclass(frozen=True)
class ControllerTrack:
    time_ns: I64
    position_m: F64
    quat_wxyz: F64
    trigger: F64
    squeeze: F64
    engaged: NDArray[np.bool_]


@dataclass(frozen=True)
class JointTrack:
    """Joint positions of one arm: ``time_ns`` (T,), ``names`` (J,), ``position`` (T, J)."""

    time_ns: I64
    names: tuple[str, ...]
    position: F64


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
        arms, commands, markers, cameras, tactile_images, controllers: tracks by name.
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


def _sorted(times: list[int], *columns: list[Any]) -> tuple[I64, list[list[Any]]]:
    t = np.asarray(times, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    return t[order], [[c[i] for i in order] for c in columns]


def _nan_rows(rows: list[Any], width: int) -> F64:
    out = np.full((len(rows), width), np.nan)
    for i, r in enumerate(rows):
        if r is not None:
            out[i] = r
    return out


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
        if topic.endswith("/arrows") or topic.endswith("/tcp") or topic.endswith("/target"):
            return False
        if topic.startswith("/camera/"):
            return images
        if topic.startswith("/tactile/") and topic.endswith("/image"):
            return tactile_images
        return not topic.endswith("/pose")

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
        parts = topic.strip("/").split("/")
        kind, name = parts[0], parts[1] if len(parts) > 1 else ""
        leaf = parts[-1]
        if kind == "camera" or (kind == "tactile" and leaf == "image"):
            t, (msgs,) = _sorted([x[0] for x in items], [x[1] for x in items])
            track = ImageTrack(t, tuple(msgs))
            (ep.cameras if kind == "camera" else ep.tactile_images)[name] = track
            continue
        decoded = [json.loads(x[1]) for x in items]
        if kind == "arm" and leaf == "state":
            ep.arms[name] = _arm_track(decoded)
        elif kind == "arm" and leaf == "command":
            ep.commands[name] = _command_track(decoded)
        elif kind == "tactile" and leaf == "markers":
            ep.markers[name] = _marker_track(decoded)
        elif kind == "arm" and leaf == "joints":
            t, (pos,) = _sorted([m["time_ns"] for m in decoded], [m["position"] for m in decoded])
            ep.joints[name] = JointTrack(t, tuple(decoded[0]["names"]), np.asarray(pos, np.float64))
        elif kind == "controller" and leaf == "input":
            ep.controllers[name] = _controller_track(decoded)
        elif topic == "/events":
            ep.events = sorted(
                ((int(d["time_ns"]), d["name"], d.get("detail", {})) for d in decoded),
                key=lambda e: e[0],
            )
    return ep


def _arm_track(msgs: list[dict[str, Any]]) -> ArmTrack:
    t, (pos, quat, wrench, width, force, holding) = _sorted(
        [m["time_ns"] for m in msgs],
        [m["position_m"] for m in msgs],
        [m["quat_wxyz"] for m in msgs],
        [m["wrench_tcp"] for m in msgs],
        [m["gripper_width_m"] for m in msgs],
        [m["gripper_force_n"] for m in msgs],
        [m["holding"] for m in msgs],
    )
    return ArmTrack(
        time_ns=t,
        position_m=np.asarray(pos, dtype=np.float64).reshape(-1, 3),
        quat_wxyz=np.asarray(quat, dtype=np.float64).reshape(-1, 4),
        wrench_tcp=np.asarray(wrench, dtype=np.float64).reshape(-1, 6),
        gripper_width_m=np.asarray(width, dtype=np.float64),
        gripper_force_n=np.asarray(force, dtype=np.float64),
        holding=np.asarray(holding, dtype=bool),
    )


def _command_track(msgs: list[dict[str, Any]]) -> CommandTrack:
    t, (pos, quat, width, accepted) = _sorted(
        [m["time_ns"] for m in msgs],
        [m.get("position_m") for m in msgs],
        [m.get("quat_wxyz") for m in msgs],
        [m.get("gripper_width_m") for m in msgs],
        [m.get("accepted", True) for m in msgs],
    )
    return CommandTrack(
        time_ns=t,
        position_m=_nan_rows(pos, 3),
        quat_wxyz=_nan_rows(quat, 4),
        gripper_width_m=np.array([np.nan if w is None else w for w in width], dtype=np.float64),
        accepted=np.asarray(accepted, dtype=bool),
    )


def _marker_track(msgs: list[dict[str, Any]]) -> MarkerTrack:
    t, (idx, flow, ref, valid, inferred, fvalid, size) = _sorted(
        [m["time_ns"] for m in msgs],
        [m["index"] for m in msgs],
        [m["flow_px"] for m in msgs],
        [m["reference_px"] for m in msgs],
        [m["valid"] for m in msgs],
        [m["inferred"] for m in msgs],
        [m["frame_valid"] for m in msgs],
        [m["image_size"] for m in msgs],
    )
    counts = {len(f) for f in flow}
    if len(counts) > 1:
        raise BadRecordingError(f"marker count changes within the episode: {sorted(counts)}")
    n = (counts.pop() // 2) if counts else 0
    return MarkerTrack(
        time_ns=t,
        index=np.asarray(idx, dtype=np.int64),
        flow_px=np.asarray(flow, dtype=np.float32).reshape(-1, n, 2),
        reference_px=np.asarray(ref[0] if ref else [], dtype=np.float64).reshape(n, 2),
        valid=np.asarray(valid, dtype=bool).reshape(-1, n),
        inferred=np.asarray(inferred, dtype=bool).reshape(-1, n),
        frame_valid=np.asarray(fvalid, dtype=bool),
        image_size=tuple(size[0]) if size else (0, 0),  # type: ignore[arg-type]
    )


def _controller_track(msgs: list[dict[str, Any]]) -> ControllerTrack:
    t, (pos, quat, trig, sq, eng) = _sorted(
        [m["time_ns"] for m in msgs],
        [m["position_m"] for m in msgs],
        [m["quat_wxyz"] for m in msgs],
        [m["trigger"] for m in msgs],
        [m["squeeze"] for m in msgs],
        [m["engaged"] for m in msgs],
    )
    return ControllerTrack(
        time_ns=t,
        position_m=np.asarray(pos, dtype=np.float64).reshape(-1, 3),
        quat_wxyz=np.asarray(quat, dtype=np.float64).reshape(-1, 4),
        trigger=np.asarray(trig, dtype=np.float64),
        squeeze=np.asarray(sq, dtype=np.float64),
        engaged=np.asarray(eng, dtype=bool),
    )
