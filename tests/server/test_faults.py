"""Bad input and faults: each gets a clear error or a safe hold; the server stays up."""

from __future__ import annotations

import base64
import json
import logging
import os
import socket
import struct
import time
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed

from tactar.server import CameraFeed, Rig, ServerThread
from tactar.tactile._profile import load_profile
from tests.server.server_doubles import (
    TOKEN,
    ManualFeed,
    PatternCamera,
    WsClient,
    hello,
    make_settings,
    server_state,
    wait_for,
    xr_frame,
)
from tests.teleop.teleop_doubles import RecordingRobot


def controller(server: ServerThread) -> WsClient:
    ws = WsClient(f"{server.ws_url}?token={TOKEN}")
    ws.send(hello())
    assert ws.next_json("welcome")["role"] == "control"
    return ws


def engage(ws: WsClient) -> int:
    ws.send(xr_frame(0))
    ws.send(xr_frame(1, grip=True))
    ws.send(xr_frame(2, grip=True, dx=0.001))
    # the echo of frame 2 means the control thread has applied it
    ws.next_json("state", where=lambda m: m["arms"]["main"]["engaged"]
                 and m["echo"] is not None and m["echo"]["seq"] == 2)
    return 3


def still_up(server: ServerThread) -> dict:
    return server_state(server.url)


@pytest.mark.parametrize(
    ("payload", "code"),
    [
        ("{not json", "malformed"),
        ("[1, 2, 3]", "malformed"),
        ('{"no_type": 1}', "malformed"),
        ('{"type": "teleport", "where": "mars"}', "unknown_type"),
        ('{"type": "ping"}', "malformed"),
        ('{"type": "ping", "t_client_ms": "soon"}', "malformed"),
    ],
)
def test_malformed_json_gets_an_error_and_is_counted(server: ServerThread, payload: str,
                                                     code: str) -> None:
    with controller(server) as ws:
        ws.send(payload)
        err = ws.next_json("error")
        assert err["code"] == code and err["message"]
        ws.send('{"type": "ping", "t_client_ms": 5}')
        assert ws.next_json("pong")["t_client_ms"] == 5
    assert still_up(server)["errors"][code] >= 1


def test_binary_uplink_is_refused(server: ServerThread) -> None:
    with controller(server) as ws:
        ws.send(b"\x00\xff" * 100)
        assert ws.next_json("error")["code"] == "binary_unsupported"
    assert still_up(server)["errors"]["binary_unsupported"] == 1


def test_message_before_hello(server: ServerThread) -> None:
    with WsClient(server.ws_url) as ws:
        ws.send('{"type": "ping", "t_client_ms": 1}')
        assert ws.next_json("error")["code"] == "hello_required"


def test_huge_messages(server: ServerThread, robot: RecordingRobot) -> None:
    with controller(server) as ws:
        ws.send(json.dumps({"type": "ping", "t_client_ms": 1, "pad": "x" * 40_000}))
        assert ws.next_json("error")["code"] == "too_large"
    with controller(server) as ws, pytest.raises(ConnectionClosed) as info:
        ws.send("x" * (2 * 1024 * 1024))  # above ws_max_size: the connection is closed
        ws.next_json("never")
    # 1009 "message too big"; when the server closes while the client is still writing,
    # the close frame may be lost in the reset
    assert info.value.rcvd is None or info.value.rcvd.code == 1009
    assert still_up(server)["arms"]["main"]["engaged"] is False
    assert ("target", "main") not in robot.calls


def test_wrong_schema_version_is_refused_and_closed(server: ServerThread) -> None:
    with WsClient(f"{server.ws_url}?token={TOKEN}") as ws:
        ws.send(json.dumps({"type": "hello", "schema": 99}))
        err = ws.next_json("error")
        assert err["code"] == "schema_mismatch" and "reload" in err["message"]
        with pytest.raises(ConnectionClosed) as info:
            ws.next_json("never")
        assert info.value.rcvd.code == 4001
    assert still_up(server)["controller_id"] is None


@pytest.mark.parametrize("bad", ["NaN", "null", "Infinity", "1e999"])
def test_nan_pose_holds_the_arm(server: ServerThread, robot: RecordingRobot, bad: str) -> None:
    with controller(server) as ws:
        seq = engage(ws)
        n_targets = len(robot.targets)
        frame = xr_frame(seq, grip=True, dx=0.002)
        frame = frame.replace('"position": [0.202', f'"position": [{bad}')
        assert bad in frame
        ws.send(frame)
        err = ws.next_json("error")
        assert err["code"] == "invalid_value"
        state = ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
        assert "invalid" in state["arms"]["main"]["fault"]
        assert robot.holding["main"] and len(robot.targets) == n_targets


def test_zero_quaternion_holds_the_arm(server: ServerThread, robot: RecordingRobot) -> None:
    with controller(server) as ws:
        seq = engage(ws)
        ws.send(xr_frame(seq, grip=True).replace("[0.0, 0.0, 0.0, 1.0]", "[0, 0, 0, 0]"))
        assert ws.next_json("error")["code"] == "invalid_value"
        ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])


def test_watcher_cannot_drive(server: ServerThread, robot: RecordingRobot) -> None:
    with controller(server) as owner, WsClient(server.ws_url) as intruder:
        intruder.send(hello())
        assert intruder.next_json("welcome")["role"] == "watch"
        for seq, grip in enumerate([False, True, True, True]):
            intruder.send(xr_frame(seq, grip=grip, dx=0.01 * seq))
        assert intruder.next_json("error")["code"] == "not_controller"
        intruder.send('{"type": "command", "name": "start_episode"}')  # counted, not re-sent
        intruder.send('{"type": "ping", "t_client_ms": 1}')
        intruder.next_json("pong")
        owner.send('{"type": "ping", "t_client_ms": 1}')
        owner.next_json("pong")
    state = still_up(server)
    assert state["errors"]["not_controller"] == 5
    assert ("target", "main") not in robot.calls and state["recording"]["state"] == "idle"


def test_second_client_with_a_wrong_token_only_watches(server: ServerThread) -> None:
    with WsClient(f"{server.ws_url}?token=guess-guess") as ws:
        ws.send(hello())
        welcome = ws.next_json("welcome")
        assert welcome["role"] == "watch" and "token" in welcome["reason"]


def test_client_vanishing_mid_clutch_holds(server: ServerThread, robot: RecordingRobot) -> None:
    ws = controller(server)
    engage(ws)
    ws.ws.socket.close()  # no close handshake: the client just disappears
    wait_for(lambda: still_up(server)["controller_id"] is None)
    state = still_up(server)
    assert state["arms"]["main"]["engaged"] is False
    assert robot.calls[-1] == ("hold", "main") or ("hold", "main") in robot.calls
    assert state["arms"]["main"]["fault"] in ("client gone", "deadman: no uplink for 200 ms")


def test_deadman_when_the_uplink_stops(server: ServerThread, robot: RecordingRobot) -> None:
    with controller(server) as ws:
        engage(ws)
        n_targets = len(robot.targets)
        # the socket stays open but no xr_frame comes: the deadman releases the clutch
        state = ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
        assert state["arms"]["main"]["fault"] == "deadman: no uplink for 200 ms"
        assert robot.holding["main"] and len(robot.targets) == n_targets
        assert state["arms"]["main"]["holding"] is True


def test_tracking_lost_holds(server: ServerThread, robot: RecordingRobot) -> None:
    with controller(server) as ws:
        seq = engage(ws)
        ws.send(xr_frame(seq, tracked=False, grip=True))
        state = ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
        assert state["arms"]["main"]["fault"] == "tracking lost"


def test_sensor_that_stops_is_reported_stale(server: ServerThread, feed: ManualFeed) -> None:
    with WsClient(server.ws_url) as ws:
        ws.send(hello())
        ws.next_json("welcome")
        feed.emit()
        ev = ws.next_json("event", where=lambda m: m["name"] == "sensor_stale")
        assert ev["detail"]["sensor"] == "main_gel"
        assert still_up(server)["sensors"]["main_gel"]["stale"] is True
        feed.emit()
        ws.next_json("event", where=lambda m: m["name"] == "sensor_ok")
    assert still_up(server)["sensors"]["main_gel"]["frames"] == 2


def test_stale_or_repeated_sequence_numbers_are_ignored(server: ServerThread,
                                                        robot: RecordingRobot) -> None:
    with controller(server) as ws:
        seq = engage(ws)
        n = len(robot.targets)
        ws.send(xr_frame(seq - 2, grip=True, dx=0.002))  # older than the last one
        ws.send('{"type": "ping", "t_client_ms": 2}')
        ws.next_json("pong")
        assert len(robot.targets) == n


def test_a_flood_of_bad_messages_is_counted_and_survived(server: ServerThread,
                                                         robot: RecordingRobot) -> None:
    with controller(server) as ws:
        for i in range(3000):
            ws.send("{bad" if i % 2 else b"\x00")
        for _ in range(60):  # a ping that met a full queue is dropped too: ask again
            ws.send('{"type": "ping", "t_client_ms": 7}')
            try:
                assert ws.next_json("pong", timeout_s=0.5)["t_client_ms"] == 7
                break
            except TimeoutError:
                continue
        else:
            raise AssertionError("no pong after the flood")
    state = still_up(server)
    handled = state["errors"].get("malformed", 0) + state["errors"].get("binary_unsupported", 0)
    assert handled + state["uplink_overflow"] >= 3000
    assert ("target", "main") not in robot.calls


def _masked_frame(opcode: int, payload: bytes) -> bytes:
    """A client-to-server WebSocket frame (RFC 6455: clients mask), payload < 64 KiB."""
    mask = os.urandom(4)
    n = len(payload)
    length = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack("!H", n)
    body = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    return bytes([0x80 | opcode]) + length + mask + body


def test_shutdown_with_a_client_that_stopped_reading_and_is_closing(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A viewer that stops reading, then sends its close frame, must not break Ctrl-C."""
    camera = CameraFeed(PatternCamera(size=(480, 640)), name="wrist", rate_hz=30.0,
                        jpeg_quality=95)
    rig = Rig(robot=RecordingRobot(), feeds=[ManualFeed()], cameras=[camera],
              wrench_profile=load_profile("ft-6axis"))
    srv = ServerThread(make_settings(tmp_path), rig=rig).start()
    sock = socket.create_connection(("127.0.0.1", srv.port))
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
                     f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                     "Sec-WebSocket-Version: 13\r\n\r\n".encode())
        assert sock.recv(12) == b"HTTP/1.1 101"
        sock.sendall(_masked_frame(0x1, hello().encode()))
        # never read: camera frames pile up until the server's writes back up
        wait_for(lambda: srv.core.hub.clients and
                 max(c.stats.dropped for c in srv.core.hub.clients.values()) > 5, timeout_s=20)
        sock.sendall(_masked_frame(0x8, struct.pack("!H", 1000)))  # then say goodbye
        time.sleep(0.2)
        with caplog.at_level(logging.WARNING):
            srv.close()
    finally:
        sock.close()
    assert srv.error is None, f"the server's run loop raised {srv.error!r}"
    assert not srv._thread.is_alive()
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR], caplog.text
