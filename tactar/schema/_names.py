"""The name of every stream: its recorded topic and its dataset key, made and parsed here.

A rig names its parts for people (``main/gelsight-mini``, ``main/wrist``); files and
datasets need one spelling that survives as a topic level and a key prefix.
:func:`stream_name` is that spelling, for every recorder (the server, ``record --sim``,
``eval --record``), so an episode of a task exports to the same keys whoever recorded it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum


def stream_name(name: str) -> str:
    """The one recorded and exported spelling of a rig name: every character that is not
    a letter, digit or ``_`` becomes ``_`` (``main/gelsight-mini`` -> ``main_gelsight_mini``).
    """
    return re.sub(r"[^A-Za-z0-9_]", "_", name.strip()) or "_"


def pad_name(arm: str, profile: str) -> str:
    """The rig name of a gel pad of ``arm`` with sensor ``profile`` (``main/gelsight-mini``)."""
    return f"{arm}/{profile}"


def camera_name(arm: str, camera: str = "wrist") -> str:
    """The rig name of a camera on ``arm`` (``main/wrist``)."""
    return f"{arm}/{camera}"


# ------------------------------------------------------------------------------ topics


class Stream(StrEnum):
    """Every kind of channel of an episode file (docs/data.md)."""

    ARM_STATE = "arm/state"
    ARM_TCP = "arm/tcp"
    """Display copy of the TCP pose (``foxglove.FrameTransform``)."""
    COMMAND = "arm/command"
    TARGET = "arm/target"
    """Display copy of the commanded target (``foxglove.PoseInFrame``)."""
    JOINTS = "arm/joints"
    MARKERS = "tactile/markers"
    ARROWS = "tactile/arrows"
    """Display copy of the tactile arrows (``foxglove.SceneUpdate``)."""
    TACTILE_IMAGE = "tactile/image"
    CAMERA = "camera/image"
    CONTROLLER_INPUT = "controller/input"
    CONTROLLER_POSE = "controller/pose"
    """Display copy of the controller pose (``foxglove.PoseInFrame``)."""
    OBJECT_POSE = "object/pose"
    EVENTS = "events"

    @property
    def display(self) -> bool:
        """A copy for viewers (Foxglove); readers of the data skip it."""
        return self in _DISPLAY


_DISPLAY = {Stream.ARM_TCP, Stream.TARGET, Stream.ARROWS, Stream.CONTROLLER_POSE}
EVENTS_TOPIC = "/events"
WORLD_FRAME = "world"


@dataclass(frozen=True)
class TopicName:
    """A parsed topic: its stream kind and the (recorded) name of the part."""

    stream: Stream
    name: str


def topic(stream: Stream, name: str = "") -> str:
    """The topic of ``stream`` for the part ``name`` (a rig name or a recorded one)."""
    if stream is Stream.EVENTS:
        return EVENTS_TOPIC
    group, leaf = stream.value.split("/")
    return f"/{group}/{stream_name(name)}/{leaf}"


def parse_topic(value: str) -> TopicName | None:
    """The stream and part of a topic, or None for a topic tactar does not write."""
    if value == EVENTS_TOPIC:
        return TopicName(Stream.EVENTS, "")
    parts = value.strip("/").split("/")
    if len(parts) != 3:
        return None
    try:
        return TopicName(Stream(f"{parts[0]}/{parts[2]}"), parts[1])
    except ValueError:
        return None


def tcp_frame(arm: str) -> str:
    """The frame id of an arm's TCP in display messages."""
    return f"{stream_name(arm)}_tcp"


# ------------------------------------------------------------------------ dataset keys


class Key(StrEnum):
    """The per-part keys of an exported dataset (``data/<name>_<key>``; docs/data.md)."""

    ROBOT_TCP_POSE = "robot_tcp_pose"
    ROBOT_TCP_WRENCH = "robot_tcp_wrench"
    ROBOT_GRIPPER_WIDTH = "robot_gripper_width"
    ROBOT_GRIPPER_FORCE = "robot_gripper_force"
    TARGET_TCP_POSE = "target_tcp_pose"
    TARGET_GRIPPER_WIDTH = "target_gripper_width"
    MARKER_OFFSET = "marker_offset"
    MARKER_VALID = "marker_valid"
    MARKER_OFFSET_EMB = "marker_offset_emb"
    OBJECT_POSE = "object_pose"
    IMAGE = "img"


TIMESTAMP_KEY = "timestamp"
ACTION_KEY = "action"
_BY_LENGTH = sorted(Key, key=lambda k: -len(k.value))  # longest suffix first


@dataclass(frozen=True)
class DatasetKey:
    """A parsed dataset key: which key of which part."""

    key: Key
    name: str


def dataset_key(key: Key, name: str) -> str:
    """``<name>_<key>`` for the part ``name`` (a rig name or a recorded one)."""
    return f"{stream_name(name)}_{key.value}"


def parse_dataset_key(value: str) -> DatasetKey | None:
    """Which key of which part ``value`` is; None for ``timestamp``, ``action`` and
    keys tactar does not write."""
    for key in _BY_LENGTH:
        suffix = f"_{key.value}"
        if value.endswith(suffix) and len(value) > len(suffix):
            return DatasetKey(key, value[: -len(suffix)])
    return None


def names_with(keys: list[str] | set[str] | tuple[str, ...], key: Key) -> tuple[str, ...]:
    """The parts that have ``key`` among ``keys``, sorted."""
    found = (parse_dataset_key(k) for k in keys)
    return tuple(sorted(k.name for k in found if k is not None and k.key is key))


def is_image_key(value: str) -> bool:
    """The key holds camera images ((T, H, W, 3) uint8 RGB)."""
    parsed = parse_dataset_key(value)
    return parsed is not None and parsed.key is Key.IMAGE
