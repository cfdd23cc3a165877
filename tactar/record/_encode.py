"""Turning queued recorder items into MCAP messages (runs on the writer thread)."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from tactar.record import _schemas as S  # noqa: N812 - short name for the schema module
from tactar.record._errors import RecordingError
from tactar.record._file import EpisodeFile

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

    def _display(self, topic: str, t: int) -> bool:
        """Rate-limit a display copy to ``display_rate_hz`` (by capture time)."""
        due = self._display_due.get(topic)
        if due is not None and due - 1_000_000_000 < t < due:
            return False
        self._display_due[topic] = t + round(1e9 / self.config.display_rate_hz) - 2_000_000
        return True

    def write(self, f: EpisodeFile, kind: str, payload: tuple[str, tuple[Any, ...], int]) -> int:
        """Encode one queued item into ``f``; returns the number of messages written."""
        topic, args, pub = payload
        n0 = sum(f.counts.values())
        if kind == "arm":
            arm, st = args
            T, tgt = st.T_world_tcp, st.T_world_target
            msg = {
                "time_ns": int(st.time_ns),
                "position_m": T.position.tolist(),
                "quat_wxyz": T.quat_wxyz.tolist(),
                "wrench_tcp": np.asarray(st.wrench_tcp, dtype=np.float64).reshape(6).tolist(),
                "gripper_width_m": float(st.gripper_width_m),
                "gripper_force_n": float(st.gripper_force_n),
                "holding": bool(st.holding),
                "target_position_m": None if tgt is None else tgt.position.tolist(),
                "target_quat_wxyz": None if tgt is None else tgt.quat_wxyz.tolist(),
            }
            t = int(st.time_ns)
            f.add(topic, "tactar.ArmState", S.dumps(msg), log_ns=t, publish_ns=pub)
            if self._display(S.arm_tf_topic(arm), t):
                tf = S.frame_transform(t, S.WORLD_FRAME, S.tcp_frame(arm), T)
                f.add(
                    S.arm_tf_topic(arm),
                    "foxglove.FrameTransform",
                    S.dumps(tf),
                    log_ns=t,
                    publish_ns=pub,
                )
        elif kind == "cmd":
            arm, T, width, force, accepted, source, t = args
            msg = {
                "time_ns": t,
                "position_m": None if T is None else T.position.tolist(),
                "quat_wxyz": None if T is None else T.quat_wxyz.tolist(),
                "gripper_width_m": None if width is None else float(width),
                "gripper_max_force_n": None if force is None else float(force),
                "accepted": bool(accepted),
                "source": source,
            }
            f.add(topic, "tactar.Command", S.dumps(msg), log_ns=t, publish_ns=pub)
            if T is not None and self._display(S.target_pose_topic(arm), t):
                pose = S.pose_in_frame(t, S.WORLD_FRAME, T)
                f.add(
                    S.target_pose_topic(arm),
                    "foxglove.PoseInFrame",
                    S.dumps(pose),
                    log_ns=t,
                    publish_ns=pub,
                )
        elif kind == "markers":
            sensor, fr, arrows = args
            t = int(fr.time_ns)
            msg = {
                "time_ns": t,
                "index": int(fr.index),
                "image_size": [int(fr.image_size[0]), int(fr.image_size[1])],
                "frame_valid": bool(fr.frame_valid),
                "flow_px": S.rounded(fr.flow_px),
                "reference_px": S.rounded(fr.reference_px),
                "valid": np.asarray(fr.valid, dtype=np.int8).tolist(),
                "inferred": np.asarray(fr.inferred, dtype=np.int8).tolist(),
            }
            f.add(topic, "tactar.MarkerFrame", S.dumps(msg), log_ns=t, publish_ns=pub)
            if arrows is None:
                profile = self._profile(sensor)
                if profile is not None and profile.kind == "optical":
                    from tactar.tactile.field import marker_arrows

                    arrows = marker_arrows(profile, fr)
            if arrows is not None:
                info = self.config.sensors.get(sensor)
                frame_id = S.tcp_frame(info.arm if info else "main")
                upd = S.scene_update_arrows(
                    t, frame_id, sensor, arrows.start_tcp, arrows.end_tcp, arrows.heat
                )
                f.add(S.arrows_topic(sensor), "foxglove.SceneUpdate", upd, log_ns=t, publish_ns=pub)
        elif kind == "image":
            name, t, jpeg, image = args
            if jpeg is None:
                import cv2

                ok, buf = cv2.imencode(
                    ".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality]
                )
                if not ok:
                    raise RecordingError(f"JPEG encoding failed for {name}")
                jpeg = buf.tobytes()
            data = S.compressed_image_bytes(t, name, jpeg)
            f.add(topic, "foxglove.CompressedImage", data, log_ns=t, publish_ns=pub)
        elif kind == "controller":
            hand, T, t, trigger, squeeze, buttons, engaged = args
            msg = {
                "time_ns": t,
                "position_m": T.position.tolist(),
                "quat_wxyz": T.quat_wxyz.tolist(),
                "trigger": trigger,
                "squeeze": squeeze,
                "buttons": [int(b) for b in buttons],
                "engaged": bool(engaged),
            }
            f.add(topic, "tactar.ControllerInput", S.dumps(msg), log_ns=t, publish_ns=pub)
            if self._display(S.controller_pose_topic(hand), t):
                pose = S.pose_in_frame(t, S.WORLD_FRAME, T)
                f.add(
                    S.controller_pose_topic(hand),
                    "foxglove.PoseInFrame",
                    S.dumps(pose),
                    log_ns=t,
                    publish_ns=pub,
                )
        elif kind == "joints":
            names, position, t = args
            msg = {"time_ns": t, "names": list(names), "position": list(position)}
            f.add(topic, "tactar.JointState", S.dumps(msg), log_ns=t, publish_ns=pub)
        elif kind == "event":
            name, detail, t = args
            msg = {"time_ns": t, "name": name, "detail": detail}
            f.add(topic, "tactar.Event", S.dumps(msg), log_ns=t, publish_ns=pub)
        return sum(f.counts.values()) - n0
