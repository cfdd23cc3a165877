"""Every wire message survives a round trip; the binary layout matches docs/protocol.md."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from tactar.geometry import Transform, quat_from_axis_angle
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
        T_xr_tcp=POSE, gripper_width_m=0.05, gripper_force_n=3.0, engaged=True, holding=False)},
        recording=p.RecordingStatus(state="recording", episode=2, elapsed_s=1.5, saved=2),
        controller_id=3, echo=p.Echo(seq=7, t_client_ms=123.5, held_ms=2.0)),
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
    for t in (*p.UPLINK_TYPES, "welcome", "state", "pong", "event", "error"):
        assert f"`{t}`" in doc, t
    for code in p.ErrorMsg.model_fields["code"].annotation.__args__:
        assert re.search(rf"\| `{code}` \|", doc), code
