"""Wire messages of the teleoperation protocol (docs/protocol.md), one source of truth.

JSON messages are pydantic models tagged by ``type``; binary frames (arrow arrays, JPEG
images) are packed and unpacked by :func:`pack_binary` / :func:`unpack_binary`.
Quaternions on the wire are ``[x, y, z, w]`` (WebXR order), in fields named
``quaternion_xyzw``; :func:`pose_to_wire` / :func:`pose_from_wire` are the only places that
convert, through :mod:`tactar.geometry`.
"""

from __future__ import annotations

import base64
import struct
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, model_validator

from tactar.geometry import Transform, wxyz_to_xyzw, xyzw_to_wxyz
from tactar.robot import TwinBody, TwinElement, TwinMesh, TwinPoses, TwinScene
from tactar.tactile import ArrowField

SCHEMA_VERSION = 3
"""Bumped on any change to a message or the binary layout (2: the twin, ``tcp_force_n``;
3: ``driver``, the ``plan`` message)."""

_Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[_Finite, _Finite, _Finite]
Vec4 = tuple[_Finite, _Finite, _Finite, _Finite]


class _Msg(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


class WirePose(_Msg):
    """A pose on the wire: position (m) and rotation as ``[x, y, z, w]``."""

    position: Vec3
    quaternion_xyzw: Vec4


def pose_to_wire(T: Transform) -> WirePose:
    """A :class:`Transform` (wxyz inside) as a wire pose (xyzw)."""
    return WirePose(
        position=tuple(T.position.tolist()),
        quaternion_xyzw=tuple(wxyz_to_xyzw(T.quat_wxyz).tolist()),
    )


def pose_from_wire(pose: WirePose) -> Transform:
    """A wire pose as a :class:`Transform`; raises ValueError for a zero quaternion."""
    return Transform(
        position=np.asarray(pose.position, dtype=np.float64),
        quat_wxyz=xyzw_to_wxyz(np.asarray(pose.quaternion_xyzw, dtype=np.float64)),
    )


# ---------------------------------------------------------------------------- uplink


class Buttons(_Msg):
    """Pressed state of the Quest Touch buttons (xr-standard gamepad mapping)."""

    trigger: bool = False
    grip: bool = False
    thumbstick: bool = False
    primary: bool = False
    """A on the right controller, X on the left."""
    secondary: bool = False
    """B on the right controller, Y on the left."""


class Hand(_Msg):
    """One controller in one XR frame; pose of the grip space in ``local-floor``."""

    tracked: bool
    position: Vec3 | None = None
    """Required when ``tracked``: a tracked hand without a pose is an invalid frame."""
    quaternion_xyzw: Vec4 | None = None
    trigger: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.0
    grip: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.0
    buttons: Buttons = Buttons()
    thumbstick: tuple[
        Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)],
        Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)],
    ] = (0.0, 0.0)

    @model_validator(mode="after")
    def _pose_when_tracked(self) -> Hand:
        if self.tracked and (self.position is None or self.quaternion_xyzw is None):
            raise ValueError("a tracked hand needs position and quaternion_xyzw")
        return self


class Hello(_Msg):
    type: Literal["hello"] = "hello"
    schema_: int = Field(alias="schema")
    client: Annotated[str, Field(max_length=100)] = ""
    want_control: bool = True

    model_config = ConfigDict(extra="ignore", frozen=True, populate_by_name=True)


class XRFrame(_Msg):
    """The controller's uplink, one per XR animation frame."""

    type: Literal["xr_frame"] = "xr_frame"
    seq: Annotated[int, Field(ge=0)]
    t_client_ms: _Finite
    hands: dict[Literal["left", "right"], Hand] = Field(default_factory=dict)


class Ping(_Msg):
    type: Literal["ping"] = "ping"
    t_client_ms: _Finite


CommandName = Literal[
    "start_episode",
    "stop_episode",
    "discard_episode",
    "reset_tactile",
    "take_control",
    "release_control",
]


class Command(_Msg):
    type: Literal["command"] = "command"
    name: CommandName
    arm: str | None = None


class CalibrationMsg(_Msg):
    """Set (or reset) the pose of the robot world frame in ``local-floor``."""

    type: Literal["calibration"] = "calibration"
    action: Literal["set", "reset"] = "set"
    T_xr_world: WirePose | None = None


Uplink = Annotated[Hello | XRFrame | Ping | Command | CalibrationMsg, Field(discriminator="type")]
UPLINK_TYPES = ("hello", "xr_frame", "ping", "command", "calibration")
uplink_adapter: TypeAdapter[Hello | XRFrame | Ping | Command | CalibrationMsg] = TypeAdapter(
    Uplink
)


# -------------------------------------------------------------------------- downlink


class ArmInfo(_Msg):
    name: str
    hand: Literal["left", "right"]
    mode: Literal["translation", "translation_yaw", "full"]
    gripper_max_width_m: float


class SensorInfo(_Msg):
    name: str
    arm: str
    kind: Literal["optical", "force"]
    rate_hz: float
    marker_count: int


class CameraInfo(_Msg):
    name: str
    rate_hz: float
    jpeg_quality: int


BUTTON_ACTIONS: dict[str, str] = {
    "grip": "clutch (hold to move)",
    "trigger": "gripper",
    "primary": "start / stop episode",
    "secondary": "discard episode",
    "thumbstick": "reset tactile reference",
}


class RigInfo(_Msg):
    """The client-independent part of ``welcome`` (also ``GET /api/protocol``)."""

    schema_: int = Field(default=SCHEMA_VERSION, alias="schema")
    arms: list[ArmInfo]
    sensors: list[SensorInfo]
    cameras: list[CameraInfo]
    buttons: dict[str, str] = Field(default_factory=lambda: dict(BUTTON_ACTIONS))
    state_hz: float
    T_xr_world: WirePose
    simulated: bool = False
    """The arms are simulated (the page draws the twin opaque in AR too)."""
    twin: bool = False
    """A ``scene`` message follows the welcome and kind-3 frames carry the body poses."""

    model_config = ConfigDict(extra="ignore", frozen=True, populate_by_name=True)


class Welcome(RigInfo):
    type: Literal["welcome"] = "welcome"
    client_id: int
    role: Literal["control", "watch"]
    reason: str = ""


class ArmFlags(_Msg):
    """What every view of an arm says, the ``state`` message and ``GET /api/state`` alike."""

    gripper_width_m: float
    gripper_force_n: float
    engaged: bool
    """The clutch is engaged: the arm follows its controller."""
    holding: bool
    """The arm holds its position (no target)."""
    fault: str = ""
    """Why the clutch was released by the server (deadman, jump guard, ...), or ""."""
    tcp_force_n: float = 0.0
    """Magnitude of the external force on the TCP (N): contact, for the haptics and HUD."""
    driver: Literal["teleop", "policy", "hold"] = "hold"
    """Who drives the arm: the operator (clutch engaged), the policy, or nobody (it holds)."""


class ArmStateMsg(ArmFlags):
    T_xr_tcp: WirePose


class RecordingStatus(_Msg):
    state: Literal["idle", "recording"] = "idle"
    episode: int = 0
    elapsed_s: float = 0.0
    saved: int = 0
    recorder: str = "none"
    path: str = ""
    dropped: int = 0


class Echo(_Msg):
    seq: int
    t_client_ms: float
    held_ms: float


class StateMsg(_Msg):
    type: Literal["state"] = "state"
    t_server_ns: int
    arms: dict[str, ArmStateMsg]
    recording: RecordingStatus
    controller_id: int | None
    echo: Echo | None = None


class Pong(_Msg):
    type: Literal["pong"] = "pong"
    t_client_ms: float
    t_server_ns: int


class Event(_Msg):
    type: Literal["event"] = "event"
    name: Literal[
        "control", "recording", "calibration", "tactile_reset", "sensor_stale", "sensor_ok",
        "policy", "intervention_start", "intervention_end"
    ]
    detail: dict[str, object] = Field(default_factory=dict)


class PlanMsg(_Msg):
    """The slow policy's newest chunk for one arm: where its actions take the TCP."""

    type: Literal["plan"] = "plan"
    arm: str
    index: Annotated[int, Field(ge=0)]
    """Plans so far; a new index starts a new executed path in the page."""
    points_xr: list[Vec3]
    """TCP positions of the chunk's actions, in WebXR ``local-floor`` (m); the first is one
    step from the TCP at the observation the chunk was sampled from."""
    skipped: Annotated[int, Field(ge=0)] = 0
    """Its first actions already past when it arrived (latency matching): the arm goes on
    from ``points_xr[skipped]``."""
    age_ms: Annotated[float, Field(ge=0)]
    """How long ago the plan was installed when this message left the server."""
    rate_hz: Annotated[float, Field(ge=0)]
    """Plans per second over the last few (the slow policy's rate)."""


class TwinBodyMsg(_Msg):
    name: str
    role: Literal["world", "arm", "object"]
    arm: str | None = None
    moving: bool
    T_world_body: WirePose
    """Robot world frame; final for a body that does not move."""


class TwinElementMsg(_Msg):
    body: Annotated[int, Field(ge=0)]
    shape: Literal["plane", "sphere", "capsule", "ellipsoid", "cylinder", "box", "mesh"]
    size: Vec3
    """MuJoCo's sizes: half extents, radius and half length along z, ... (m)."""
    rgba: Vec4
    T_body_element: WirePose
    mesh: Annotated[int, Field(ge=0)] | None = None
    name: str = ""


class TwinMeshMsg(_Msg):
    vertex_count: Annotated[int, Field(ge=0)]
    face_count: Annotated[int, Field(ge=0)]
    vertices_b64: str
    """Base64 of ``vertex_count`` x 3 little-endian float32 (m, the element's frame)."""
    faces_b64: str
    """Base64 of ``face_count`` x 3 little-endian uint32 vertex indices."""


class SceneMsg(_Msg):
    """The digital twin's description, sent once after ``welcome`` (also ``GET /api/scene``)."""

    type: Literal["scene"] = "scene"
    frame: Literal["world"] = "world"
    bodies: list[TwinBodyMsg]
    elements: list[TwinElementMsg]
    meshes: list[TwinMeshMsg] = Field(default_factory=list)
    moving: list[int]
    """Indices into ``bodies`` in the order of the kind-3 frames' poses."""


def scene_to_wire(scene: TwinScene) -> SceneMsg:
    return SceneMsg(
        bodies=[TwinBodyMsg(name=b.name, role=b.role, arm=b.arm, moving=b.moving,
                            T_world_body=pose_to_wire(b.T_world_body)) for b in scene.bodies],
        elements=[TwinElementMsg(body=e.body, shape=e.shape, size=e.size, rgba=e.rgba,
                                 T_body_element=pose_to_wire(e.T_body_element), mesh=e.mesh,
                                 name=e.name) for e in scene.elements],
        meshes=[TwinMeshMsg(
            vertex_count=len(mesh.vertices), face_count=len(mesh.faces),
            vertices_b64=base64.b64encode(mesh.vertices.astype("<f4").tobytes()).decode(),
            faces_b64=base64.b64encode(mesh.faces.astype("<u4").tobytes()).decode(),
        ) for mesh in scene.meshes],
        moving=list(scene.moving),
    )


def scene_from_wire(msg: SceneMsg) -> TwinScene:
    """The description back; raises ValueError for indices or mesh data that do not fit."""
    n = len(msg.bodies)
    if any(e.body >= n for e in msg.elements) or any(not 0 <= i < n for i in msg.moving):
        raise ValueError("scene: a body index past the body list")
    if any(e.mesh is not None and e.mesh >= len(msg.meshes) for e in msg.elements):
        raise ValueError("scene: a mesh index past the mesh list")
    meshes = []
    for mesh in msg.meshes:
        v = np.frombuffer(base64.b64decode(mesh.vertices_b64), dtype="<f4")
        f = np.frombuffer(base64.b64decode(mesh.faces_b64), dtype="<u4")
        if v.size != 3 * mesh.vertex_count or f.size != 3 * mesh.face_count:
            raise ValueError("scene: mesh data does not match its counts")
        if f.size and int(f.max()) >= mesh.vertex_count:
            raise ValueError("scene: a mesh face points past its vertices")
        meshes.append(TwinMesh(v.reshape(-1, 3).astype(np.float32),
                               f.reshape(-1, 3).astype(np.uint32)))
    return TwinScene(
        bodies=tuple(TwinBody(name=b.name, role=b.role, arm=b.arm, moving=b.moving,
                              T_world_body=pose_from_wire(b.T_world_body)) for b in msg.bodies),
        elements=tuple(TwinElement(body=e.body, shape=e.shape, size=e.size, rgba=e.rgba,
                                   T_body_element=pose_from_wire(e.T_body_element), mesh=e.mesh,
                                   name=e.name) for e in msg.elements),
        meshes=tuple(meshes),
    )


ErrorCode = Literal[
    "malformed",
    "unknown_type",
    "hello_required",
    "schema_mismatch",
    "too_large",
    "binary_unsupported",
    "invalid_value",
    "not_controller",
    "control_denied",
]


class ErrorMsg(_Msg):
    type: Literal["error"] = "error"
    code: ErrorCode
    message: str
    seq: int | None = None


Downlink = Annotated[
    Welcome | SceneMsg | StateMsg | PlanMsg | Pong | Event | ErrorMsg, Field(discriminator="type")
]
downlink_adapter: TypeAdapter[
    Welcome | SceneMsg | StateMsg | PlanMsg | Pong | Event | ErrorMsg
] = TypeAdapter(Downlink)


def to_json(msg: _Msg) -> str:
    """Serialise a message with its wire field names (``schema``, not ``schema_``)."""
    return msg.model_dump_json(by_alias=True)


# ---------------------------------------------------------------------------- binary

MAGIC = b"TACT"
KIND_ARROWS = 1
KIND_JPEG = 2
KIND_TWIN = 3
TWIN_STREAM = "twin"
_HEADER = struct.Struct("<4sBBHqqII")
HEADER_BYTES = _HEADER.size  # 32
_ARROW_FLOATS = 7


@dataclass(frozen=True)
class BinaryFrame:
    """A decoded binary downlink frame.

    Attributes:
        kind: :data:`KIND_ARROWS` or :data:`KIND_JPEG`.
        name: sensor or camera name.
        t_capture_ns / t_send_ns: server-clock times (int64 ns).
        index: frame number within the stream.
        arrows: (N, 7) float32 ``[sx, sy, sz, ex, ey, ez, heat]`` for arrows, else None.
        jpeg: the JPEG bytes for a camera frame, else None.
        twin: (N, 7) float32 ``[px, py, pz, qx, qy, qz, qw]`` of the moving bodies (robot
            world frame) for a twin frame, else None.
        visible: (E,) bool per scene element for a twin frame, else None.
    """

    kind: int
    name: str
    t_capture_ns: int
    t_send_ns: int
    index: int
    arrows: NDArray[np.float32] | None = None
    jpeg: bytes | None = None
    twin: NDArray[np.float32] | None = None
    visible: NDArray[np.bool_] | None = None


def _pad4(n: int) -> int:
    return (n + 3) & ~3


def _pack(kind: int, name: str, t_capture_ns: int, t_send_ns: int, index: int,
          count: int, payload: bytes) -> bytes:
    raw = name.encode("utf-8")
    if len(raw) > 0xFFFF:
        raise ValueError("stream name too long")
    header = _HEADER.pack(MAGIC, kind, SCHEMA_VERSION, len(raw), t_capture_ns, t_send_ns,
                          index & 0xFFFFFFFF, count)
    return b"".join((header, raw, b"\0" * (_pad4(len(raw)) - len(raw)), payload))


def pack_arrows(name: str, field: ArrowField, *, t_capture_ns: int, t_send_ns: int,
                index: int) -> bytes:
    """An arrow field (TCP frame) as a kind-1 binary frame."""
    n = field.count
    rec = np.empty((n, _ARROW_FLOATS), dtype="<f4")
    rec[:, 0:3] = field.start_tcp
    rec[:, 3:6] = field.end_tcp
    rec[:, 6] = field.heat
    return _pack(KIND_ARROWS, name, t_capture_ns, t_send_ns, index, n, rec.tobytes())


def pack_jpeg(name: str, jpeg: bytes, *, t_capture_ns: int, t_send_ns: int,
              index: int) -> bytes:
    """A JPEG image as a kind-2 binary frame."""
    return _pack(KIND_JPEG, name, t_capture_ns, t_send_ns, index, len(jpeg), jpeg)


def pack_twin(poses: TwinPoses, *, t_send_ns: int, index: int) -> bytes:
    """Body poses as a kind-3 frame: N x 7 float32 ``[p, q_xyzw]``, then uint32 E and E
    visibility bits (LSB first), padded to 4 bytes."""
    n = len(poses.position)
    rec = np.empty((n, 7), dtype="<f4")
    rec[:, 0:3] = poses.position
    rec[:, 3:6] = poses.quat_wxyz[:, 1:4]
    rec[:, 6] = poses.quat_wxyz[:, 0]
    bits = np.packbits(np.asarray(poses.visible, bool), bitorder="little").tobytes()
    tail = struct.pack("<I", len(poses.visible)) + bits + b"\0" * (_pad4(len(bits)) - len(bits))
    return _pack(KIND_TWIN, TWIN_STREAM, poses.time_ns, t_send_ns, index, n,
                 rec.tobytes() + tail)


def unpack_binary(data: bytes) -> BinaryFrame:
    """Decode a binary frame; raises ValueError when it is not one."""
    if len(data) < HEADER_BYTES:
        raise ValueError(f"binary frame shorter than its {HEADER_BYTES}-byte header")
    magic, kind, version, name_len, t_cap, t_send, index, count = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ValueError("binary frame without the TACT magic")
    if version != SCHEMA_VERSION:
        raise ValueError(f"binary frame of schema {version}, expected {SCHEMA_VERSION}")
    start = HEADER_BYTES + _pad4(name_len)
    name = data[HEADER_BYTES:HEADER_BYTES + name_len].decode("utf-8")
    payload = data[start:]
    if kind == KIND_ARROWS:
        if len(payload) != count * _ARROW_FLOATS * 4:
            raise ValueError("arrow payload length does not match its count")
        arrows = np.frombuffer(payload, dtype="<f4").reshape(count, _ARROW_FLOATS)
        return BinaryFrame(kind, name, t_cap, t_send, index, arrows=arrows)
    if kind == KIND_JPEG:
        if len(payload) != count:
            raise ValueError("JPEG payload length does not match its count")
        return BinaryFrame(kind, name, t_cap, t_send, index, jpeg=bytes(payload))
    if kind == KIND_TWIN:
        body_bytes = count * 28
        if len(payload) < body_bytes + 4:
            raise ValueError("twin payload shorter than its poses")
        (elements,) = struct.unpack_from("<I", payload, body_bytes)
        nbits = (elements + 7) // 8
        if len(payload) != body_bytes + 4 + _pad4(nbits):
            raise ValueError("twin payload length does not match its counts")
        poses = np.frombuffer(payload[:body_bytes], dtype="<f4").reshape(count, 7)
        bits = np.frombuffer(payload[body_bytes + 4:body_bytes + 4 + nbits], dtype=np.uint8)
        visible = np.unpackbits(bits, bitorder="little")[:elements].astype(bool)
        return BinaryFrame(kind, name, t_cap, t_send, index, twin=poses, visible=visible)
    raise ValueError(f"unknown binary frame kind {kind}")
