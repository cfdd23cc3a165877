"""Channel layout of a tactar episode: topics, schemas and the JSON message builders.

Every message is JSON (``json`` message encoding, ``jsonschema`` schema encoding), so the
files open in Foxglove as they are. Display channels use Foxglove's well-known schemas
(``foxglove.FrameTransform``, ``foxglove.PoseInFrame``, ``foxglove.CompressedImage``,
``foxglove.SceneUpdate``); raw data channels use named ``tactar.*`` schemas whose fields
carry their units (see docs/data.md).
"""

from __future__ import annotations

import base64
import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tactar.geometry import Transform

FORMAT = "tactar-mcap/1"
WORLD_FRAME = "world"

# ------------------------------------------------------------------------------- topics


def _n(name: str) -> str:
    """A name as one topic level ("main/wrench" -> "main_wrench")."""
    return name.replace("/", "_").strip() or "_"


def arm_state_topic(arm: str) -> str:
    return f"/arm/{_n(arm)}/state"


def arm_tf_topic(arm: str) -> str:
    return f"/arm/{_n(arm)}/tcp"


def command_topic(arm: str) -> str:
    return f"/arm/{_n(arm)}/command"


def target_pose_topic(arm: str) -> str:
    return f"/arm/{_n(arm)}/target"


def markers_topic(sensor: str) -> str:
    return f"/tactile/{_n(sensor)}/markers"


def arrows_topic(sensor: str) -> str:
    return f"/tactile/{_n(sensor)}/arrows"


def tactile_image_topic(sensor: str) -> str:
    return f"/tactile/{_n(sensor)}/image"


def camera_topic(camera: str) -> str:
    return f"/camera/{_n(camera)}/image"


def controller_pose_topic(hand: str) -> str:
    return f"/controller/{_n(hand)}/pose"


def controller_input_topic(hand: str) -> str:
    return f"/controller/{_n(hand)}/input"


def joints_topic(arm: str) -> str:
    return f"/arm/{_n(arm)}/joints"


EVENTS_TOPIC = "/events"


def tcp_frame(arm: str) -> str:
    return f"{_n(arm)}_tcp"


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


def _heat_rgb(heat: NDArray[np.float32]) -> NDArray[np.float64]:
    """Blue (0) -> green -> red (1), the colours the headset uses for arrow length."""
    h = np.clip(np.asarray(heat, dtype=np.float64), 0.0, 1.0)
    r = np.clip(2.0 * h - 1.0, 0.0, 1.0)
    b = np.clip(1.0 - 2.0 * h, 0.0, 1.0)
    g = 1.0 - r - b
    return np.stack([r, g, b], axis=1)


def _quat_x_to(direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3) unit vectors -> (N, 4) wxyz quaternions rotating +x onto them."""
    x = np.array([1.0, 0.0, 0.0])
    axis = np.cross(x, direction)  # (N, 3)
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
    rgb = _heat_rgb(np.asarray(heat))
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
