"""The live loop holds (issue 10): the real server over real sockets, with hostile clients.

Each test reproduces one way the loop used to break: a stalled or slow control thread, a
flooding watcher, a client that stops reading, a foreign page, a token in the logs.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from websockets.exceptions import InvalidStatus

from tactar.server import CameraFeed, Rig, ServerThread
from tactar.tactile._profile import load_profile
from tests.server.server_doubles import (
    HTTP,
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
from tests.server.test_faults import _masked_frame, controller, engage
from tests.teleop.teleop_doubles import RecordingRobot


class Pacer(threading.Thread):
    """Sends the controller's frames at 120 Hz with the grip held until stopped."""

    def __init__(self, ws: WsClient, seq: int) -> None:
        super().__init__(daemon=True)
        self.ws, self.seq = ws, seq
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.is_set():
            self.ws.send(xr_frame(self.seq, grip=True, dx=0.001 + 1e-5 * (self.seq % 50)))
            self.seq += 1
            time.sleep(1 / 120)

    def stop(self) -> int:
        self.halt.set()
        self.join(timeout=5)
        return self.seq


def faults_seen(ws: WsClient, seconds: float) -> list[str]:
    """Every distinct non-empty arm fault in the state stream for ``seconds``."""
    seen: list[str] = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        try:
            msg = ws.next_json("state", timeout_s=left)
        except TimeoutError:
            break
        fault = msg["arms"]["main"]["fault"]
        if fault and fault not in seen:
            seen.append(fault)
    return seen


# ------------------------------------------------------------------ control thread


def test_frames_waiting_behind_a_slow_job_do_not_trip_the_deadman(
        server: ServerThread, robot: RecordingRobot) -> None:
    """The deadman measures the link (frames arriving), not how fast they are applied."""
    with controller(server) as ws:
        pacer = Pacer(ws, engage(ws))
        pacer.start()
        try:
            time.sleep(0.2)
            server.core.control.submit(time.sleep, 0.35)  # slow, but not a stall (0.5 s)
            faults = faults_seen(ws, 1.0)
            final = ws.next_json("state")["arms"]["main"]
        finally:
            pacer.stop()
    assert faults == [], faults
    assert final["engaged"] is True


def test_a_stalled_control_loop_holds_the_arms_and_says_so(
        server: ServerThread, robot: RecordingRobot) -> None:
    with controller(server) as ws:
        pacer = Pacer(ws, engage(ws))
        pacer.start()
        try:
            server.core.control.submit(time.sleep, 1.2)
            wait_for(lambda: server_state(server.url)["fault"], timeout_s=5)
            during = server_state(server.url)
            health = HTTP.get(f"{server.url}/api/health", timeout=10)
            holds_during = robot.calls.count(("hold", "main"))
            wait_for(lambda: not server_state(server.url)["fault"], timeout_s=5)
            after = ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
        finally:
            pacer.stop()
    assert "stalled" in during["fault"] and during["control"]["stalls"] == 1
    assert health.status_code == 503 and "stalled" in health.json()["reason"]
    assert holds_during >= 1  # the watchdog held the arm while the loop was stuck
    # when the loop beats again the clutch is released: the grip must be pressed again
    assert "stalled" in after["arms"]["main"]["fault"]


def test_rest_state_answers_while_the_control_thread_is_busy(server: ServerThread) -> None:
    server.core.control.submit(time.sleep, 0.4)
    time.sleep(0.05)
    t0 = time.monotonic()
    body = server_state(server.url)
    assert time.monotonic() - t0 < 0.35  # it did not wait for the control thread
    assert "main" in body["arms"] and body["control"]["alive"]


# ---------------------------------------------------------------------- fairness


def test_a_tokenless_ping_flood_does_not_starve_the_controller(
        server: ServerThread, robot: RecordingRobot) -> None:
    flooder = WsClient(server.ws_url)
    flooder.send(hello(want_control=False))
    flooder.next_json("welcome")
    stop = threading.Event()
    sent = {"n": 0}

    def flood() -> None:
        ping = json.dumps({"type": "ping", "t_client_ms": 1.0})
        try:
            while not stop.is_set():
                flooder.send(ping)
                sent["n"] += 1
        except Exception:  # its socket is torn down below while it is still sending
            pass

    with controller(server) as ws:
        pacer = Pacer(ws, engage(ws))
        pacer.start()
        flood_thread = threading.Thread(target=flood, daemon=True)
        flood_thread.start()
        try:
            faults = faults_seen(ws, 1.5)
            body = server_state(server.url)
        finally:
            stop.set()
            last = pacer.stop()
            flooder.ws.socket.shutdown(socket.SHUT_RDWR)  # it may be blocked in a send
            flood_thread.join(timeout=5)
        echo = ws.next_json("state", where=lambda m: m["echo"] and m["echo"]["seq"] == last - 1)
        dropped = next(c for c in server_state(server.url)["clients"]
                       if c["role"] == "control")["uplink_dropped"]
    flood_client = next(c for c in body["clients"] if c["role"] == "watch")
    assert faults == [], faults
    assert echo["arms"]["main"]["engaged"]
    assert dropped == 0  # every controller frame reached the control thread
    assert sent["n"] > 500
    assert flood_client["uplink_throttled_s"] > 0  # slowed down by its own budget


# ------------------------------------------------------------- slow or foreign clients


def _raw_ws(port: int) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                 f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                 "Sec-WebSocket-Version: 13\r\n\r\n".encode())
    assert sock.recv(12) == b"HTTP/1.1 101"
    sock.sendall(_masked_frame(0x1, hello(client="never-reads", want_control=False).encode()))
    return sock


@pytest.fixture
def camera_server(tmp_path: Path) -> Iterator[ServerThread]:
    camera = CameraFeed(PatternCamera(size=(480, 640)), name="wrist", rate_hz=30.0,
                        jpeg_quality=95)
    rig = Rig(robot=RecordingRobot(), feeds=[ManualFeed()], cameras=[camera],
              wrench_profile=load_profile("ft-6axis"))
    settings = make_settings(tmp_path, streams={"client_stall_s": 1.0})
    with ServerThread(settings, rig=rig) as srv:
        yield srv


def test_a_client_that_stops_reading_is_dropped(camera_server: ServerThread) -> None:
    sock = _raw_ws(camera_server.port)
    try:
        wait_for(lambda: any(c["client"] == "never-reads"
                             for c in server_state(camera_server.url)["clients"]), timeout_s=5)
        t0 = time.monotonic()
        wait_for(lambda: not any(c["client"] == "never-reads"
                                 for c in server_state(camera_server.url)["clients"]), timeout_s=10)
        assert time.monotonic() - t0 < 10.0
        # and the server keeps serving the others
        with WsClient(camera_server.ws_url) as ws:
            ws.send(hello(want_control=False))
            assert ws.next_json("welcome")
            assert ws.next_binary(name="wrist").jpeg
    finally:
        sock.close()


def test_a_foreign_origin_is_refused(server: ServerThread) -> None:
    with pytest.raises(InvalidStatus) as info:
        WsClient(f"{server.ws_url}?token={TOKEN}", origin="https://evil.example")
    assert info.value.response.status_code == 403
    # the page's own origin is fine
    own = f"http://127.0.0.1:{server.port}"
    with WsClient(f"{server.ws_url}?token={TOKEN}", origin=own) as ws:
        ws.send(hello())
        assert ws.next_json("welcome")["role"] == "control"


def test_an_origin_listed_in_the_config_is_let_in(tmp_path: Path) -> None:
    rig = Rig(robot=RecordingRobot(), feeds=[ManualFeed()])
    settings = make_settings(tmp_path, allowed_origins=["https://dashboard.lab:8000"])
    with ServerThread(settings, rig=rig) as srv, WsClient(
            srv.ws_url, origin="https://dashboard.lab:8000") as ws:
        ws.send(hello(want_control=False))
        assert ws.next_json("welcome")["role"] == "watch"


def test_the_token_never_reaches_the_logs(tmp_path: Path) -> None:
    records: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record.getMessage())

    rig = Rig(robot=RecordingRobot(), feeds=[ManualFeed()])
    with ServerThread(make_settings(tmp_path, log_level="info"), rig=rig) as srv:
        handler = Keep()
        logging.getLogger("uvicorn.error").addHandler(handler)
        try:
            with WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
                ws.send(hello())
                ws.next_json("welcome")
            with pytest.raises(InvalidStatus):
                WsClient(f"{srv.ws_url}?token={TOKEN}", origin="https://evil.example")
        finally:
            logging.getLogger("uvicorn.error").removeHandler(handler)
    assert any("WebSocket" in r for r in records), records  # it did log the connections
    assert not any(TOKEN in r for r in records), records


# ------------------------------------------------------------------ bad uplink


def test_a_tracked_hand_without_a_pose_is_invalid(server: ServerThread,
                                                  robot: RecordingRobot) -> None:
    with controller(server) as ws:
        seq = engage(ws)
        n = len(robot.targets)
        frame = json.loads(xr_frame(seq, grip=True))
        del frame["hands"]["right"]["position"]
        ws.send(json.dumps(frame))
        err = ws.next_json("error")
        st = ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
    assert err["code"] == "invalid_value" and "position" in err["message"]
    assert st["arms"]["main"]["fault"].startswith("invalid frame")
    assert len(robot.targets) == n  # the arm did not move to the floor origin


def test_a_calibration_far_away_is_refused_and_not_saved(server: ServerThread,
                                                         tmp_path: Path) -> None:
    with controller(server) as ws:
        ws.send(json.dumps({"type": "calibration", "action": "set", "T_xr_world": {
            "position": [1.7e308, 0.0, 0.0], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]}}))
        err = ws.next_json("error")
        time.sleep(1.1)  # the same error code is repeated at most once a second
        ws.send(json.dumps({"type": "calibration", "action": "set", "T_xr_world": {
            "position": [0.0, 0.0, 0.0], "quaternion_xyzw": [0.0, 0.0, 0.0, 3.0]}}))
        err2 = ws.next_json("error", where=lambda m: "norm" in m["message"])
    assert err["code"] == "invalid_value" and "5 m" in err["message"]
    assert err2["code"] == "invalid_value"
    assert not (tmp_path / "calibration" / "xr_world.json").exists()
    assert server_state(server.url)["calibration"]["default"] is True


def test_a_client_that_keeps_flooding_is_disconnected(tmp_path: Path) -> None:
    rig = Rig(robot=RecordingRobot(), feeds=[ManualFeed()])
    settings = make_settings(tmp_path, streams={"uplink_flood_s": 0.5})
    with ServerThread(settings, rig=rig) as srv:
        flooder = WsClient(srv.ws_url)
        flooder.send(hello(want_control=False))
        flooder.next_json("welcome")
        ping = json.dumps({"type": "ping", "t_client_ms": 1.0})
        closed_with = None
        deadline = time.monotonic() + 20
        try:
            while time.monotonic() < deadline:
                flooder.send(ping)
        except Exception:
            closed_with = flooder.ws.protocol.close_rcvd
        assert closed_with is not None and closed_with.code == 1008
        assert server_state(srv.url)["clients"] == []
        with WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:  # the others are fine
            ws.send(hello())
            assert ws.next_json("welcome")["role"] == "control"
