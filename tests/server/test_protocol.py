"""Every wire message survives a round trip; the binary layout matches docs/protocol.md."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from tactar.geometry import Transform, quat_from_axis_angle
from tactar.robot import TwinBody, TwinElement, TwinMesh, TwinPoses, TwinScene
from tactar.server import protocol as p
from tactar.tactile._types import ArrowField

POSE = p.WirePose(position=(0.1, 1.2, -0.3), quaternion_xyzw=(0.0, 0.38268343, 0.0, 0.92387953))

UPLINK = [
    p.Hello(schema=1, client="quest", want_control=False),
    p.XRFrame(seq=7, t_client_ms=123.5, hands={
        "right": p.Hand(tracked=True, position=(0.1, 1.0, -0.2),
                        quaternion_xyzw=(0.0, 0.0, 0.0, 1.0), trigger=0.3, grip=1.0,
                        buttons=p.Buttons(grip=True, primary=True), thumbstick=(0.5, -1.0)),
        "left": p.Hand(tracked=False),
    }),
    p.Ping(t_client_ms=9.0),
    p.Command(name="reset_tactile", arm="main"),
    p.CalibrationMsg(action="set", T_xr_world=POSE),
]

DOWNLINK = [
    p.Welcome(client_id=3, role="control", arms=[p.ArmInfo(name="main", hand="right",
              mode="full", gripper_max_width_m=0.08)],
              sensors=[p.SensorInfo(name="g", arm="main", kind="optical", rate_hz=25.0,
                                    marker_count=63)],
              cameras=[p.CameraInfo(name="wrist", rate_hz=15.0, jpeg_quality=60)],
              state_hz=60.0, T_xr_world=POSE),
    p.StateMsg(t_server_ns=10**18, arms={"main": p.ArmStateMsg(
        T_xr_tcp=POSE, gripper_width_m=0.05, gripper_force_n=3.0, engaged=True, holding=False,
        driver="teleop")},
        recording=p.RecordingStatus(state="recording", episode=2, elapsed_s=1.5, saved=2),
        controller_id=3, echo=p.Echo(seq=7, t_client_ms=123.5, held_ms=2.0)),
    p.PlanMsg(arm="main", index=4, points_xr=[(0.1, 1.0, -0.4), (0.11, 1.0, -0.41)],
              age_ms=12.5, rate_hz=1.0),
    p.Pong(t_client_ms=9.0, t_server_ns=5),
    p.Event(name="control", detail={"controller_id": None}),
    p.ErrorMsg(code="invalid_value", message="NaN", seq=4),
]


@pytest.mark.parametrize("msg", UPLINK, ids=lambda m: m.type)
def test_uplink_round_trip(msg: p._Msg) -> None:
    text = p.to_json(msg)
    assert json.loads(text)["type"] == msg.type
    assert p.uplink_adapter.validate_json(text) == msg


@pytest.mark.parametrize("msg", DOWNLINK, ids=lambda m: m.type)
def test_downlink_round_trip(msg: p._Msg) -> None:
    text = p.to_json(msg)
    assert p.downlink_adapter.validate_json(text) == msg


def test_hello_uses_the_wire_name_schema() -> None:
    assert json.loads(p.to_json(p.Hello(schema=1)))["schema"] == 1
    assert json.loads(p.to_json(DOWNLINK[0]))["schema"] == p.SCHEMA_VERSION


def test_pose_conversion_happens_once_with_xyzw_on_the_wire() -> None:
    T = Transform(position=np.array([1.0, 2.0, 3.0]),
                  quat_wxyz=quat_from_axis_angle([0, 0, 1], 1.0))
    wire = p.pose_to_wire(T)
    assert wire.quaternion_xyzw[3] == pytest.approx(np.cos(0.5))  # w last
    back = p.pose_from_wire(wire)
    np.testing.assert_allclose(back.as_matrix(), T.as_matrix(), atol=1e-12)


def test_arrow_frame_layout() -> None:
    n = 5
    start = np.arange(n * 3, dtype=np.float32).reshape(n, 3)
    field = ArrowField(start, start + 1, np.linspace(0, 1, n, dtype=np.float32))
    data = p.pack_arrows("left_gel", field, t_capture_ns=11, t_send_ns=22, index=3)
    magic, kind, ver, name_len, t_cap, t_send, index, count = struct.unpack_from("<4sBBHqqII", data)
    assert (magic, kind, ver, name_len, t_cap, t_send, index, count) == (
        b"TACT", 1, p.SCHEMA_VERSION, 8, 11, 22, 3, n)
    payload_at = 32 + 8  # name padded to 4 bytes
    floats = np.frombuffer(data, dtype="<f4", offset=payload_at).reshape(n, 7)
    np.testing.assert_array_equal(floats[:, :3], start)
    np.testing.assert_array_equal(floats[:, 3:6], start + 1)
    frame = p.unpack_binary(data)
    assert frame.name == "left_gel" and frame.arrows.shape == (n, 7)


def test_jpeg_frame_round_trip_and_bad_frames() -> None:
    data = p.pack_jpeg("wrist", b"\xff\xd8jpeg\xff\xd9", t_capture_ns=1, t_send_ns=2, index=9)
    assert (32 + 8) % 4 == 0 and p.unpack_binary(data).jpeg == b"\xff\xd8jpeg\xff\xd9"
    for bad in (b"", b"NOPE" + bytes(28), data[:-1]):
        with pytest.raises(ValueError):
            p.unpack_binary(bad)


def test_docs_list_every_message_type_and_error_code() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    assert f"Schema version: **{p.SCHEMA_VERSION}**" in doc
    for t in (*p.UPLINK_TYPES, "welcome", "scene", "state", "plan", "pong", "event", "error"):
        assert f"`{t}`" in doc, t
    for code in p.ErrorMsg.model_fields["code"].annotation.__args__:
        assert re.search(rf"\| `{code}` \|", doc), code


def _scene() -> TwinScene:
    T = Transform(position=np.array([0.1, -0.2, 0.3]),
                  quat_wxyz=quat_from_axis_angle([1, 0, 0], 0.4))
    tetra = TwinMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32),
                     np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]], np.uint32))
    return TwinScene(
        bodies=(TwinBody("world", "world", None, False, Transform.identity()),
                TwinBody("main/hand", "arm", "main", True, T),
                TwinBody("cup", "object", None, True, T.inverse())),
        elements=(TwinElement(0, "plane", (1.0, 1.0, 0.0), (0.5, 0.5, 0.5, 1.0),
                              Transform.identity(), name="floor"),
                  TwinElement(1, "capsule", (0.02, 0.05, 0.0), (1.0, 0.0, 0.0, 1.0), T),
                  TwinElement(2, "mesh", (0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.5),
                              Transform.identity(), mesh=0)),
        meshes=(tetra,),
    )


def test_scene_message_round_trips_the_twin_description() -> None:
    scene = _scene()
    msg = p.scene_to_wire(scene)
    assert msg.moving == [1, 2] and msg.frame == "world"
    back_msg = p.downlink_adapter.validate_json(p.to_json(msg))
    assert back_msg == msg
    back = p.scene_from_wire(back_msg)
    assert [b.name for b in back.bodies] == ["world", "main/hand", "cup"]
    np.testing.assert_allclose(back.bodies[1].T_world_body.as_matrix(),
                               scene.bodies[1].T_world_body.as_matrix(), atol=1e-6)
    np.testing.assert_array_equal(back.meshes[0].faces, scene.meshes[0].faces)
    np.testing.assert_array_equal(back.meshes[0].vertices, scene.meshes[0].vertices)
    assert back.elements[2].mesh == 0 and back.elements[1].shape == "capsule"


@pytest.mark.parametrize("breakage", ["body", "moving", "mesh", "faces", "counts"])
def test_a_scene_that_does_not_fit_together_is_rejected(breakage: str) -> None:
    msg = p.scene_to_wire(_scene())
    if breakage == "body":
        msg = msg.model_copy(update={"elements": [
            msg.elements[0].model_copy(update={"body": 3})]})
    elif breakage == "moving":
        msg = msg.model_copy(update={"moving": [1, 7]})
    elif breakage == "mesh":
        msg = msg.model_copy(update={"meshes": []})
    else:
        mesh = msg.meshes[0]
        bad = (mesh.model_copy(update={"face_count": 5}) if breakage == "counts" else
               mesh.model_copy(update={"faces_b64": p.scene_to_wire(TwinScene(
                   (), (), (TwinMesh(np.zeros((4, 3), np.float32),
                                     np.full((4, 3), 9, np.uint32)),))).meshes[0].faces_b64}))
        msg = msg.model_copy(update={"meshes": [bad]})
    with pytest.raises(ValueError, match="scene"):
        p.scene_from_wire(msg)


@pytest.mark.parametrize("elements", [0, 1, 8, 9, 33])
def test_twin_frame_layout_and_round_trip(elements: int) -> None:
    rng = np.random.default_rng(elements)
    n = 4
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    visible = rng.random(elements) > 0.5
    poses = TwinPoses(time_ns=123, position=rng.normal(size=(n, 3)), quat_wxyz=q,
                      visible=visible)
    data = p.pack_twin(poses, t_send_ns=456, index=7)
    magic, kind, ver, name_len, t_cap, t_send, index, count = struct.unpack_from("<4sBBHqqII", data)
    assert (magic, kind, ver, name_len, t_cap, t_send, index, count) == (
        b"TACT", p.KIND_TWIN, p.SCHEMA_VERSION, 4, 123, 456, 7, n)
    assert len(data) % 4 == 0
    floats = np.frombuffer(data, dtype="<f4", offset=32 + 4, count=n * 7).reshape(n, 7)
    np.testing.assert_allclose(floats[:, 3:6], q[:, 1:4], atol=1e-6)  # x, y, z then w
    np.testing.assert_allclose(floats[:, 6], q[:, 0], atol=1e-6)
    frame = p.unpack_binary(data)
    assert frame.name == p.TWIN_STREAM and frame.twin is not None and frame.visible is not None
    np.testing.assert_allclose(frame.twin[:, :3], poses.position, atol=1e-6)
    np.testing.assert_array_equal(frame.visible, visible)
    with pytest.raises(ValueError, match="twin"):
        p.unpack_binary(data[:-4])
