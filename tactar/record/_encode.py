"""Turning queued recorder items into MCAP messages (runs on the writer thread).

Each queued item names its stream; the schema (:mod:`tactar.schema`) encodes it, and the
display copies Foxglove draws (TCP frames, targets, controller poses, tactile arrows) are
added at most at ``display_rate_hz``.
"""

from __future__ import annotations

import logging
from typing import Any

from tactar.record._errors import RecordingError
from tactar.record._file import EpisodeFile
from tactar.schema import (
    WORLD_FRAME,
    ArmStateMessage,
    CommandMessage,
    ControllerMessage,
    EventMessage,
    JointStateMessage,
    MarkerMessage,
    ObjectPoseMessage,
    Stream,
    compressed_image_bytes,
    dumps,
    frame_transform,
    pose_in_frame,
    scene_update_arrows,
    tcp_frame,
    topic,
)

log = logging.getLogger("tactar.record")


class MessageEncoder:
    """Data item -> data message (``tactar.*``) plus its Foxglove display message(s)."""

    def __init__(self, config: Any) -> None:
        self.config = config
        self._profiles: dict[str, Any] = {}
        self._display_due: dict[str, int] = {}

    def _profile(self, sensor: str) -> Any | None:
        if sensor not in self._profiles:
            info = self.config.sensors.get(sensor)
            profile = None
            if info is not None:
                from tactar.tactile import load_profile

                try:
                    profile = load_profile(info.profile)
                except Exception as exc:
                    log.warning("sensor %s: no profile for arrows: %s", sensor, exc)
            self._profiles[sensor] = profile
        return self._profiles[sensor]

    def _display(self, topic_: str, t: int) -> bool:
        """Rate-limit a display copy to ``display_rate_hz`` (by capture time)."""
        due = self._display_due.get(topic_)
        if due is not None and due - 1_000_000_000 < t < due:
            return False
        self._display_due[topic_] = t + round(1e9 / self.config.display_rate_hz) - 2_000_000
        return True

    def _pose_copy(self, f: EpisodeFile, stream: Stream, name: str, T: Any, t: int,
                   pub: int) -> None:
        display = topic(stream, name)
        if T is not None and self._display(display, t):
            f.add(display, "foxglove.PoseInFrame", dumps(pose_in_frame(t, WORLD_FRAME, T)),
                  log_ns=t, publish_ns=pub)

    def write(self, f: EpisodeFile, stream: Stream,
              payload: tuple[str, tuple[Any, ...], int]) -> int:
        """Encode one queued item into ``f``; returns the number of messages written."""
        name, args, pub = payload
        data_topic = topic(stream, name)
        n0 = sum(f.counts.values())
        if stream is Stream.ARM_STATE:
            (state,) = args
            t = int(state.time_ns)
            f.add(data_topic, ArmStateMessage.schema, dumps(ArmStateMessage.encode(state)),
                  log_ns=t, publish_ns=pub)
            display = topic(Stream.ARM_TCP, name)
            if self._display(display, t):
                tf = frame_transform(t, WORLD_FRAME, tcp_frame(name), state.T_world_tcp)
                f.add(display, "foxglove.FrameTransform", dumps(tf), log_ns=t, publish_ns=pub)
        elif stream is Stream.COMMAND:
            t, target, width, force, accepted, source = args
            msg = CommandMessage.encode(t, target, width, force, accepted, source)
            f.add(data_topic, CommandMessage.schema, dumps(msg), log_ns=t, publish_ns=pub)
            self._pose_copy(f, Stream.TARGET, name, target, t, pub)
        elif stream is Stream.MARKERS:
            frame, arrows = args
            t = int(frame.time_ns)
            f.add(data_topic, MarkerMessage.schema, dumps(MarkerMessage.encode(frame)),
                  log_ns=t, publish_ns=pub)
            if arrows is None:
                profile = self._profile(name)
                if profile is not None and profile.kind == "optical":
                    from tactar.tactile.field import marker_arrows

                    arrows = marker_arrows(profile, frame)
            if arrows is not None:
                info = self.config.sensors.get(name)
                upd = scene_update_arrows(t, tcp_frame(info.arm if info else "main"), name,
                                          arrows.start_tcp, arrows.end_tcp, arrows.heat)
                f.add(topic(Stream.ARROWS, name), "foxglove.SceneUpdate", upd, log_ns=t,
                      publish_ns=pub)
        elif stream in (Stream.CAMERA, Stream.TACTILE_IMAGE):
            t, jpeg, image = args
            if jpeg is None:
                import cv2

                ok, buf = cv2.imencode(
                    ".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality]
                )
                if not ok:
                    raise RecordingError(f"JPEG encoding failed for {name}")
                jpeg = buf.tobytes()
            f.add(data_topic, "foxglove.CompressedImage", compressed_image_bytes(t, name, jpeg),
                  log_ns=t, publish_ns=pub)
        elif stream is Stream.CONTROLLER_INPUT:
            t, T, trigger, squeeze, buttons, engaged = args
            msg = ControllerMessage.encode(t, T, trigger, squeeze, buttons, engaged)
            f.add(data_topic, ControllerMessage.schema, dumps(msg), log_ns=t, publish_ns=pub)
            self._pose_copy(f, Stream.CONTROLLER_POSE, name, T, t, pub)
        elif stream is Stream.JOINTS:
            t, names, position = args
            f.add(data_topic, JointStateMessage.schema,
                  dumps(JointStateMessage.encode(t, names, position)), log_ns=t, publish_ns=pub)
        elif stream is Stream.OBJECT_POSE:
            t, T = args
            f.add(data_topic, ObjectPoseMessage.schema, dumps(ObjectPoseMessage.encode(t, T)),
                  log_ns=t, publish_ns=pub)
        elif stream is Stream.EVENTS:
            t, event, detail = args
            f.add(data_topic, EventMessage.schema, dumps(EventMessage.encode(t, event, detail)),
                  log_ns=t, publish_ns=pub)
        else:
            raise RecordingError(f"the recorder does not write {stream} items")
        return sum(f.counts.values()) - n0
