"""What every channel of an episode carries: its JSON schema, its encoder and its decoder.

Every message is JSON (``json`` message encoding, ``jsonschema`` schema encoding), so the
files open in Foxglove as they are. Display channels use Foxglove's well-known schemas
(``foxglove.FrameTransform``, ``foxglove.PoseInFrame``, ``foxglove.CompressedImage``,
``foxglove.SceneUpdate``); data channels use named ``tactar.*`` schemas whose fields
carry their units (see docs/data.md). Each data channel has one message class here with
``encode`` (domain object -> JSON dict) and ``decode`` (the dicts of a channel -> a
time-sorted track of numpy arrays); the recorder, the episode reader, the exporter and the
preview all go through them.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, cast

import numpy as np
from numpy.typing import NDArray

from tactar.errors import InputError
from tactar.geometry import Transform
from tactar.robot import ArmState
from tactar.schema._names import Stream
from tactar.tactile import MarkerFrame
from tactar.tactile.field import heat_rgb

FORMAT = "tactar-mcap/1"

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]

# ------------------------------------------------------------------------------ schemas

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}


def _obj(title: str, props: dict[str, Any], description: str = "") -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": list(props),
    }


def _arr(items: dict[str, Any], description: str = "") -> dict[str, Any]:
    return {"type": "array", "items": items, "description": description}


def _num(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


_TIME = _obj("time", {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer"}})
_VEC3 = _obj("foxglove.Vector3", {"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT = _obj("foxglove.Quaternion", {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj("foxglove.Color", {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})
_ARROW = _obj(
    "foxglove.ArrowPrimitive",
    {
        "pose": _POSE,
        "shaft_length": _NUM,
        "shaft_diameter": _NUM,
        "head_length": _NUM,
        "head_diameter": _NUM,
        "color": _COLOR,
    },
    "tail at pose.position, pointing along the pose's +x",
)
_ENTITY = _obj(
    "foxglove.SceneEntity",
    {
        "timestamp": _TIME,
        "frame_id": _STR,
        "id": _STR,
        "lifetime": _obj("duration", {"sec": _INT, "nsec": _INT}),
        "frame_locked": _BOOL,
        "arrows": _arr(_ARROW),
    },
)

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransform": _obj(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": _STR,
            "child_frame_id": _STR,
            "translation": _VEC3,
            "rotation": _QUAT,
        },
        "pose of child_frame_id in parent_frame_id",
    ),
    "foxglove.PoseInFrame": _obj(
        "foxglove.PoseInFrame", {"timestamp": _TIME, "frame_id": _STR, "pose": _POSE}
    ),
    "foxglove.CompressedImage": _obj(
        "foxglove.CompressedImage",
        {
            "timestamp": _TIME,
            "frame_id": _STR,
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": _STR,
        },
    ),
    "foxglove.SceneUpdate": _obj(
        "foxglove.SceneUpdate",
        {"deletions": _arr(_obj("foxglove.SceneEntityDeletion", {})), "entities": _arr(_ENTITY)},
    ),
    "tactar.ArmState": _obj(
        "tactar.ArmState",
        {
            "time_ns": {"type": "integer"},
            "position_m": _arr(_NUM, "TCP position in the robot world frame (z-up), m"),
            "quat_wxyz": _arr(_NUM, "TCP orientation, rotation world <- tcp"),
            "wrench_tcp": _arr(_NUM, "[fx, fy, fz (N), tx, ty, tz (N m)] on the TCP, TCP frame"),
            "gripper_width_m": _num("measured finger opening, m"),
            "gripper_force_n": _num("measured grasp force, N"),
            "holding": _BOOL,
            "target_position_m": {"type": ["array", "null"], "items": _NUM},
            "target_quat_wxyz": {"type": ["array", "null"], "items": _NUM},
        },
        "measured state of one arm; time_ns is the capture time on the recording clock",
    ),
    "tactar.Command": _obj(
        "tactar.Command",
        {
            "time_ns": {"type": "integer"},
            "position_m": {"type": ["array", "null"], "items": _NUM},
            "quat_wxyz": {"type": ["array", "null"], "items": _NUM},
            "gripper_width_m": {"type": ["number", "null"]},
            "gripper_max_force_n": {"type": ["number", "null"]},
            "accepted": _BOOL,
            "source": _STR,
        },
        "the TCP target sent to the arm (robot world frame) and the gripper width target",
    ),
    "tactar.MarkerFrame": _obj(
        "tactar.MarkerFrame",
        {
            "time_ns": {"type": "integer"},
            "index": {"type": "integer"},
            "image_size": _arr(_INT, "(width, height) of the working image, px"),
            "frame_valid": _BOOL,
            "flow_px": _arr(_NUM, "(N*2) flattened [x0, y0, x1, y1, ...] flow, px"),
            "reference_px": _arr(_NUM, "(N*2) flattened reference marker positions, px"),
            "valid": _arr(_INT, "(N) 1 = detected in this frame"),
            "inferred": _arr(_INT, "(N) 1 = inferred from neighbours"),
        },
        "tracked markers of one optical tactile frame (raw flow, never display-zeroed)",
    ),
    "tactar.ControllerInput": _obj(
        "tactar.ControllerInput",
        {
            "time_ns": {"type": "integer"},
            "position_m": _arr(_NUM, "controller grip pose in the robot world frame, m"),
            "quat_wxyz": _arr(_NUM),
            "trigger": _num("index trigger 0..1"),
            "squeeze": _num("grip 0..1"),
            "buttons": _arr(_INT),
            "engaged": _BOOL,
        },
    ),
    "tactar.JointState": _obj(
        "tactar.JointState",
        {
            "time_ns": {"type": "integer"},
            "names": _arr(_STR, "joint names of the robot model (MuJoCo for the simulator)"),
            "position": _arr(_NUM, "rad for revolute joints, m for prismatic ones"),
        },
        "joint positions, for drawing the robot bodies",
    ),
    "tactar.ObjectPose": _obj(
        "tactar.ObjectPose",
        {
            "time_ns": {"type": "integer"},
            "position_m": _arr(_NUM, "object frame origin in the robot world frame (z-up), m"),
            "quat_wxyz": _arr(_NUM, "object orientation, rotation world <- object"),
        },
        "pose of a task object, as a motion-capture or fiducial tracker would give it",
    ),
    "tactar.Event": _obj(
        "tactar.Event",
        {"time_ns": {"type": "integer"}, "name": _STR, "detail": {"type": "object"}},
    ),
}

SCHEMA_BYTES: dict[str, bytes] = {
    name: json.dumps(schema, separators=(",", ":")).encode() for name, schema in SCHEMAS.items()
}

# ----------------------------------------------------------------------------- messages


def _stamp(time_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(time_ns), 1_000_000_000)
    return {"sec": max(sec, 0), "nsec": nsec}


def _pose(T: Transform) -> dict[str, Any]:
    p, q = T.position, T.quat_wxyz
    return {
        "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
        "orientation": {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])},
    }


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), default=_json_default).encode()


def frame_transform(time_ns: int, parent: str, child: str, T: Transform) -> dict[str, Any]:
    pose = _pose(T)
    return {
        "timestamp": _stamp(time_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": pose["position"],
        "rotation": pose["orientation"],
    }


def pose_in_frame(time_ns: int, frame_id: str, T: Transform) -> dict[str, Any]:
    return {"timestamp": _stamp(time_ns), "frame_id": frame_id, "pose": _pose(T)}


def compressed_image_bytes(time_ns: int, frame_id: str, data: bytes, fmt: str = "jpeg") -> bytes:
    """A ``foxglove.CompressedImage`` JSON message (base64 data), built without
    re-scanning the base64 text through the JSON encoder."""
    head = json.dumps(
        {"timestamp": _stamp(time_ns), "frame_id": frame_id, "format": fmt}, separators=(",", ":")
    )
    return b"".join([head[:-1].encode(), b',"data":"', base64.b64encode(data), b'"}'])


def _quat_x_to(direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3) unit vectors -> (N, 4) wxyz quaternions rotating +x onto them."""
    x = np.array([1.0, 0.0, 0.0])
    # x cross direction
    axis = np.stack([np.zeros(len(direction)), -direction[:, 2], direction[:, 1]], axis=1)
    w = 1.0 + direction @ x
    q = np.concatenate([w[:, None], axis], axis=1)
    flipped = w < 1e-9  # pointing along -x: turn about z
    q[flipped] = [0.0, 0.0, 0.0, 1.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def scene_update_arrows(
    time_ns: int,
    frame_id: str,
    entity_id: str,
    start: NDArray[np.floating],
    end: NDArray[np.floating],
    heat: NDArray[np.floating],
) -> bytes:
    """A ``foxglove.SceneUpdate`` JSON message: one SceneEntity of arrows.

    Tails ``start`` and heads ``end`` are (N, 3) metres in ``frame_id``; ``heat`` (N,)
    in [0, 1] colours them blue -> green -> red.
    """
    s = np.asarray(start, dtype=np.float64)
    v = np.asarray(end, dtype=np.float64) - s
    length = np.linalg.norm(v, axis=1)
    direction = v / np.maximum(length, 1e-12)[:, None]
    direction[length < 1e-12] = [0.0, 0.0, 1.0]
    q = _quat_x_to(direction)
    rgb = heat_rgb(heat)
    head = np.minimum(0.35 * length, 0.002)
    cols = np.concatenate(
        [s, q[:, 1:], q[:, :1], (length - head)[:, None], head[:, None], rgb], axis=1
    )
    arrows = ",".join(_ARROW_TEMPLATE % tuple(row) for row in cols.tolist())
    entity = {
        "timestamp": _stamp(time_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
        # every primitive list present (empty), as readers of the schema expect
        **{
            k: []
            for k in ("cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")
        },
    }
    head = json.dumps(entity, separators=(",", ":"))[:-1]
    return f'{{"deletions":[],"entities":[{head},"arrows":[{arrows}]}}]}}'.encode()


# one arrow, formatted in C (``%``) rather than through the JSON encoder: 4x faster
_ARROW_TEMPLATE = (
    '{"pose":{"position":{"x":%.6f,"y":%.6f,"z":%.6f},'
    '"orientation":{"x":%.5f,"y":%.5f,"z":%.5f,"w":%.5f}},'
    '"shaft_length":%.6f,"shaft_diameter":0.0004,"head_length":%.6f,"head_diameter":0.001,'
    '"color":{"r":%.3f,"g":%.3f,"b":%.3f,"a":1.0}}'
)


def rounded(values: NDArray[np.floating], decimals: int = 4) -> list[float]:
    return np.round(np.asarray(values, dtype=np.float64).reshape(-1), decimals).tolist()


# ------------------------------------------------------------------------- decoded tracks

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
        source: (T,) who sent it: ``teleop``, ``expert``, ``policy``.
    """

    time_ns: I64
    position_m: F64
    quat_wxyz: F64
    gripper_width_m: F64
    accepted: NDArray[np.bool_]
    source: tuple[str, ...] = ()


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
            raise InputError(f"image {i} is not a decodable JPEG")
        if size_hw is not None and img.shape[:2] != tuple(size_hw):
            img = cv2.resize(img, (size_hw[1], size_hw[0]), interpolation=cv2.INTER_AREA)
        return cast("NDArray[np.uint8]", img)  # IMREAD_COLOR / IMREAD_REDUCED_COLOR_*: 8-bit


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


@dataclass(frozen=True)
class ObjectTrack:
    """Poses of one task object: ``time_ns`` (T,), ``position_m`` (T, 3), ``quat_wxyz``
    (T, 4), robot world frame."""

    time_ns: I64
    position_m: F64
    quat_wxyz: F64




# --------------------------------------------------------------------- data messages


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


def _columns(msgs: Sequence[dict[str, Any]], *fields: str) -> tuple[I64, list[list[Any]]]:
    return _sorted([m["time_ns"] for m in msgs], *([m.get(f) for m in msgs] for f in fields))


class ArmStateMessage:
    """``/arm/<arm>/state``: the measured state of one arm."""

    stream: ClassVar[Stream] = Stream.ARM_STATE
    schema: ClassVar[str] = "tactar.ArmState"

    @staticmethod
    def encode(state: ArmState) -> dict[str, Any]:
        T, tgt = state.T_world_tcp, state.T_world_target
        return {
            "time_ns": int(state.time_ns),
            "position_m": T.position.tolist(),
            "quat_wxyz": T.quat_wxyz.tolist(),
            "wrench_tcp": np.asarray(state.wrench_tcp, dtype=np.float64).reshape(6).tolist(),
            "gripper_width_m": float(state.gripper_width_m),
            "gripper_force_n": float(state.gripper_force_n),
            "holding": bool(state.holding),
            "target_position_m": None if tgt is None else tgt.position.tolist(),
            "target_quat_wxyz": None if tgt is None else tgt.quat_wxyz.tolist(),
        }

    @staticmethod
    def decode(msgs: Sequence[dict[str, Any]]) -> ArmTrack:
        t, (pos, quat, wrench, width, force, holding) = _columns(
            msgs, "position_m", "quat_wxyz", "wrench_tcp", "gripper_width_m", "gripper_force_n",
            "holding")
        return ArmTrack(
            time_ns=t,
            position_m=np.asarray(pos, dtype=np.float64).reshape(-1, 3),
            quat_wxyz=np.asarray(quat, dtype=np.float64).reshape(-1, 4),
            wrench_tcp=np.asarray(wrench, dtype=np.float64).reshape(-1, 6),
            gripper_width_m=np.asarray(width, dtype=np.float64),
            gripper_force_n=np.asarray(force, dtype=np.float64),
            holding=np.asarray(holding, dtype=bool),
        )


class CommandMessage:
    """``/arm/<arm>/command``: a target or gripper command sent to one arm."""

    stream: ClassVar[Stream] = Stream.COMMAND
    schema: ClassVar[str] = "tactar.Command"

    @staticmethod
    def encode(time_ns: int, target: Transform | None, width_m: float | None,
               max_force_n: float | None, accepted: bool, source: str) -> dict[str, Any]:
        return {
            "time_ns": int(time_ns),
            "position_m": None if target is None else target.position.tolist(),
            "quat_wxyz": None if target is None else target.quat_wxyz.tolist(),
            "gripper_width_m": None if width_m is None else float(width_m),
            "gripper_max_force_n": None if max_force_n is None else float(max_force_n),
            "accepted": bool(accepted),
            "source": source,
        }

    @staticmethod
    def decode(msgs: Sequence[dict[str, Any]]) -> CommandTrack:
        t, (pos, quat, width, accepted, source) = _columns(
            msgs, "position_m", "quat_wxyz", "gripper_width_m", "accepted", "source")
        return CommandTrack(
            time_ns=t,
            position_m=_nan_rows(pos, 3),
            quat_wxyz=_nan_rows(quat, 4),
            gripper_width_m=np.array([np.nan if w is None else w for w in width],
                                     dtype=np.float64),
            accepted=np.asarray([True if a is None else a for a in accepted], dtype=bool),
            source=tuple(str(s or "") for s in source),
        )


class MarkerMessage:
    """``/tactile/<sensor>/markers``: the tracked markers of one tactile frame (raw flow)."""

    stream: ClassVar[Stream] = Stream.MARKERS
    schema: ClassVar[str] = "tactar.MarkerFrame"

    @staticmethod
    def encode(frame: MarkerFrame) -> dict[str, Any]:
        return {
            "time_ns": int(frame.time_ns),
            "index": int(frame.index),
            "image_size": [int(frame.image_size[0]), int(frame.image_size[1])],
            "frame_valid": bool(frame.frame_valid),
            "flow_px": rounded(frame.flow_px),
            "reference_px": rounded(frame.reference_px),
            "valid": np.asarray(frame.valid, dtype=np.int8).tolist(),
            "inferred": np.asarray(frame.inferred, dtype=np.int8).tolist(),
        }

    @staticmethod
    def decode(msgs: Sequence[dict[str, Any]]) -> MarkerTrack:
        t, (idx, flow, ref, valid, inferred, fvalid, size) = _columns(
            msgs, "index", "flow_px", "reference_px", "valid", "inferred", "frame_valid",
            "image_size")
        counts = {len(f) for f in flow}
        if len(counts) > 1:
            raise ValueError(f"marker count changes within the episode: {sorted(counts)}")
        n = (counts.pop() // 2) if counts else 0
        return MarkerTrack(
            time_ns=t,
            index=np.asarray(idx, dtype=np.int64),
            flow_px=np.asarray(flow, dtype=np.float32).reshape(-1, n, 2),
            reference_px=np.asarray(ref[0] if ref else [], dtype=np.float64).reshape(n, 2),
            valid=np.asarray(valid, dtype=bool).reshape(-1, n),
            inferred=np.asarray(inferred, dtype=bool).reshape(-1, n),
            frame_valid=np.asarray(fvalid, dtype=bool),
            image_size=(int(size[0][0]), int(size[0][1])) if size else (0, 0),
        )


class ControllerMessage:
    """``/controller/<hand>/input``: one controller in one XR frame (robot world frame)."""

    stream: ClassVar[Stream] = Stream.CONTROLLER_INPUT
    schema: ClassVar[str] = "tactar.ControllerInput"
    BUTTONS: ClassVar[tuple[str, ...]] = ("trigger", "grip", "thumbstick", "primary",
                                          "secondary")

    @staticmethod
    def encode(time_ns: int, T_world_ctrl: Transform, trigger: float, squeeze: float,
               buttons: Sequence[bool], engaged: bool) -> dict[str, Any]:
        return {
            "time_ns": int(time_ns),
            "position_m": T_world_ctrl.position.tolist(),
            "quat_wxyz": T_world_ctrl.quat_wxyz.tolist(),
            "trigger": float(trigger),
            "squeeze": float(squeeze),
            "buttons": [int(b) for b in buttons],
            "engaged": bool(engaged),
        }

    @staticmethod
    def decode(msgs: Sequence[dict[str, Any]]) -> ControllerTrack:
        t, (pos, quat, trig, sq, eng) = _columns(
            msgs, "position_m", "quat_wxyz", "trigger", "squeeze", "engaged")
        return ControllerTrack(
            time_ns=t,
            position_m=np.asarray(pos, dtype=np.float64).reshape(-1, 3),
            quat_wxyz=np.asarray(quat, dtype=np.float64).reshape(-1, 4),
            trigger=np.asarray(trig, dtype=np.float64),
            squeeze=np.asarray(sq, dtype=np.float64),
            engaged=np.asarray(eng, dtype=bool),
        )


class JointStateMessage:
    """``/arm/<arm>/joints``: joint positions, for drawing the robot bodies."""

    stream: ClassVar[Stream] = Stream.JOINTS
    schema: ClassVar[str] = "tactar.JointState"

    @staticmethod
    def encode(time_ns: int, names: Sequence[str], position: Sequence[float]) -> dict[str, Any]:
        return {"time_ns": int(time_ns), "names": list(names),
                "position": [float(x) for x in position]}

    @staticmethod
    def decode(msgs: Sequence[dict[str, Any]]) -> JointTrack:
        t, (pos,) = _columns(msgs, "position")
        return JointTrack(t, tuple(msgs[0]["names"]) if msgs else (),
                          np.asarray(pos, np.float64))


class EventMessage:
    """``/events``: something that happened (``first_contact``, ``hold``, ...)."""

    stream: ClassVar[Stream] = Stream.EVENTS
    schema: ClassVar[str] = "tactar.Event"

    @staticmethod
    def encode(time_ns: int, name: str, detail: dict[str, Any]) -> dict[str, Any]:
        return {"time_ns": int(time_ns), "name": name, "detail": detail}

    @staticmethod
    def decode(msgs: Sequence[dict[str, Any]]) -> list[tuple[int, str, dict[str, Any]]]:
        return sorted(((int(d["time_ns"]), d["name"], d.get("detail", {})) for d in msgs),
                      key=lambda e: e[0])


class ObjectPoseMessage:
    """``/object/<name>/pose``: a task object's pose in the robot world frame."""

    stream: ClassVar[Stream] = Stream.OBJECT_POSE
    schema: ClassVar[str] = "tactar.ObjectPose"

    @staticmethod
    def encode(time_ns: int, T_world_object: Transform) -> dict[str, Any]:
        return {"time_ns": int(time_ns), "position_m": T_world_object.position.tolist(),
                "quat_wxyz": T_world_object.quat_wxyz.tolist()}

    @staticmethod
    def decode(msgs: Sequence[dict[str, Any]]) -> ObjectTrack:
        t, (pos, quat) = _columns(msgs, "position_m", "quat_wxyz")
        return ObjectTrack(t, np.asarray(pos, dtype=np.float64).reshape(-1, 3),
                           np.asarray(quat, dtype=np.float64).reshape(-1, 4))
