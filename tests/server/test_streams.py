"""Send slots drop instead of buffering; cameras, buttons, calibration over the socket."""

from __future__ import annotations

import json
import ssl
from pathlib import Path

import httpx
import numpy as np
from cryptography import x509

from tactar.server import CameraFeed, Rig, ServerThread, certificate_fingerprint, ensure_certificate
from tactar.server._hub import Client
from tactar.teleop import calibration_path
from tests.server.server_doubles import (
    TOKEN,
    ManualFeed,
    PatternCamera,
    WsClient,
    hello,
    make_settings,
    wait_for,
    xr_frame,
)
from tests.teleop.teleop_doubles import RecordingRobot


def test_a_slow_client_gets_drops_not_a_queue() -> None:
    client = Client(1, websocket=None, has_token=False)  # type: ignore[arg-type]
    client.greeted = True
    for i in range(1000):  # the sender never runs: nothing is sent
        client.offer("state", f"s{i}")
        client.offer("arrows/g", b"a%d" % i)
        client.offer("cam/wrist", b"c%d" % i, bulk=True)
    for i in range(500):
        client.reply(f"r{i}")
    assert client.pending <= 3 + 64
    assert client.stats.dropped == 3 * 999 and client.stats.replies_dropped == 500 - 64
    # order: replies, then fast streams, then bulk; each stream only its newest message
    out = [client._next() for _ in range(client.pending)]
    assert out[-3:] == ["s999", b"a999", b"c999"]


def test_camera_frames_stream_as_jpeg(tmp_path: Path) -> None:
    import cv2

    cam = CameraFeed(PatternCamera(), name="wrist", rate_hz=15.0, jpeg_quality=50)
    rig = Rig(robot=RecordingRobot(), cameras=[cam])
    with ServerThread(make_settings(tmp_path), rig=rig) as srv, WsClient(srv.ws_url) as ws:
        ws.send(hello())
        welcome = ws.next_json("welcome")
        assert welcome["cameras"] == [{"name": "wrist", "rate_hz": 15.0, "jpeg_quality": 50}]
        frame = ws.next_binary(name="wrist")
        image = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (240, 320, 3)


def test_buttons_drive_recording_and_tactile_reset(server: ServerThread, feed: ManualFeed) -> None:
    with WsClient(f"{server.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        ws.next_json("welcome")
        ws.send(xr_frame(0))
        ws.send(xr_frame(1, buttons={"primary": True}))  # A: start
        ev = ws.next_json("event", where=lambda m: m["name"] == "recording")
        assert ev["detail"]["state"] == "recording"
        ws.send(xr_frame(2))
        ws.send(xr_frame(3, buttons={"primary": True}))  # A again: stop (saved)
        ev = ws.next_json("event", where=lambda m: m["name"] == "recording")
        assert ev["detail"]["state"] == "idle" and ev["detail"]["saved"] == 1
        ws.send(xr_frame(4, buttons={"secondary": True}))  # B: discard the last one
        ev = ws.next_json("event", where=lambda m: m["name"] == "recording")
        assert ev["detail"]["saved"] == 0
        ws.send(xr_frame(5, buttons={"thumbstick": True}))
        ev = ws.next_json("event", where=lambda m: m["name"] == "tactile_reset")
        assert ev["detail"]["sensors"] == ["main_gel"] and feed.resets == 1
        ws.send(json.dumps({"type": "command", "name": "start_episode"}))
        ws.next_json("event", where=lambda m: m["name"] == "recording")
    assert httpx.get(f"{server.url}/api/state").json()["recording"]["state"] == "recording"


def test_calibration_is_stored_and_loaded_next_time(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    pose = {"position": [0.5, 0.0, -1.0], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]}
    with ServerThread(settings, rig=Rig(robot=RecordingRobot())) as srv, \
            WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        default = ws.next_json("welcome")["T_xr_world"]
        assert default != pose
        ws.send(json.dumps({"type": "calibration", "action": "set", "T_xr_world": pose}))
        ev = ws.next_json("event", where=lambda m: m["name"] == "calibration")
        assert ev["detail"]["T_xr_world"] == pose
    assert calibration_path(settings.calibration_dir).is_file()
    with ServerThread(settings, rig=Rig(robot=RecordingRobot())) as srv, \
            WsClient(srv.ws_url) as ws:
        ws.send(hello())
        assert ws.next_json("welcome")["T_xr_world"] == pose
        # the state's TCP pose is in local-floor through the stored calibration
        state = ws.next_json("state")
        np.testing.assert_allclose(state["arms"]["main"]["T_xr_tcp"]["position"],
                                   [0.5 + 0.45, 0.0, -1.0 + 0.3], atol=1e-9)


def test_certificate_covers_loopback_and_hostname_and_is_reused(tmp_path: Path) -> None:
    import socket

    first = ensure_certificate(tmp_path / "tls")
    assert first.created and (first.key.stat().st_mode & 0o077) == 0
    cert = x509.load_pem_x509_certificate(first.cert.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "127.0.0.1" in {str(a) for a in san.get_values_for_type(x509.IPAddress)}
    assert socket.gethostname() in san.get_values_for_type(x509.DNSName)
    again = ensure_certificate(tmp_path / "tls")
    assert not again.created
    assert certificate_fingerprint(again.cert) == certificate_fingerprint(first.cert)


def test_https_and_wss_with_the_self_signed_certificate(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, tls=True)
    with ServerThread(settings, rig=Rig(robot=RecordingRobot())) as srv:
        assert srv.url.startswith("https://") and srv.cert is not None
        ctx = ssl.create_default_context(cafile=str(srv.cert.cert))
        assert httpx.get(f"{srv.url}/api/health", verify=ctx).status_code == 200
        with WsClient(f"{srv.ws_url}?token={TOKEN}", ssl=ctx) as ws:
            ws.send(hello())
            assert ws.next_json("welcome")["role"] == "control"
        # the certificate sits in the user's config dir and is reused
        assert srv.cert.cert.parent == settings.resolved_config_dir() / "tls"


def test_a_stalled_socket_gets_drops_while_others_stay_live(tmp_path: Path) -> None:
    import socket

    from websockets.sync.client import connect

    cam = CameraFeed(PatternCamera(fps=30.0, size=(480, 640)), name="wrist", rate_hz=30.0,
                     jpeg_quality=90)
    rig = Rig(robot=RecordingRobot(), cameras=[cam])
    with ServerThread(make_settings(tmp_path), rig=rig) as srv:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", srv.port))
        stalled = connect(f"{srv.ws_url}", sock=sock, max_queue=1, max_size=None)
        stalled.send(hello(client="stalled"))
        with WsClient(srv.ws_url, close_timeout=1) as live:
            live.send(hello(client="live"))
            live.next_json("welcome")

            def stalled_client() -> dict | None:
                clients = httpx.get(f"{srv.url}/api/state").json()["clients"]
                mine = [c for c in clients if c["client"] == "stalled"]
                return mine[0] if mine and mine[0]["dropped"] > 20 else None

            info = wait_for(stalled_client, timeout_s=30)
            assert info["pending"] <= 2 + 64  # one slot per stream (+ bounded replies)
            # the live client still gets fresh frames
            first = live.next_json("state")["t_server_ns"]
            later = live.next_json("state", where=lambda m: m["t_server_ns"] > first)
            assert later["t_server_ns"] > first
        stalled.socket.close()


def test_tracking_in_a_worker_process_streams_arrows(tmp_path: Path) -> None:
    import functools

    from tactar.bench.server import _SyntheticTactileSource
    from tactar.server import ProcessTactileFeed
    from tactar.tactile import load_profile

    profile = load_profile("gelsight-mini")
    factory = functools.partial(_SyntheticTactileSource, "gelsight-mini", fps=30.0, seed=0)
    feed = ProcessTactileFeed(profile, factory, name="left_gel", arm="main")
    frames: list[object] = []
    feed.add_frame_callback(frames.append)
    rig = Rig(robot=RecordingRobot(), feeds=[feed])
    with ServerThread(make_settings(tmp_path), rig=rig) as srv, \
            WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        welcome = ws.next_json("welcome")
        assert welcome["sensors"][0]["name"] == "left_gel"
        frame = ws.next_binary(name="left_gel", timeout_s=60)  # the child imports first
        assert frame.arrows.shape == (63, 7) and np.all(np.isfinite(frame.arrows))
        ws.send(json.dumps({"type": "command", "name": "reset_tactile"}))
        ev = ws.next_json("event", where=lambda m: m["name"] == "tactile_reset")
        assert ev["detail"]["sensors"] == ["left_gel"]
        assert frames and frames[-1].marker_count == 63
        assert feed.alive
    assert not feed.alive  # the worker process ends with the server


def test_configured_real_sensor_is_tracked_in_a_worker(tmp_path: Path) -> None:
    import cv2

    from tactar.server import build_rig
    from tactar.tactile.synth import synthetic_sequence

    folder = tmp_path / "gel_images"
    folder.mkdir()
    for i, image in enumerate(synthetic_sequence("gelsight-mini", "shear", n_frames=20).images):
        cv2.imwrite(str(folder / f"{i:03d}.png"), image)
    settings = make_settings(tmp_path, sim=False, sim_cameras=False, record=False, sensors=[
        {"name": "right_gel", "profile": "gelsight-mini", "source": str(folder), "arm": "main"}])
    rig = build_rig(settings)
    with ServerThread(settings, rig=rig) as srv, WsClient(srv.ws_url) as ws:
        ws.send(hello())
        assert ws.next_json("welcome")["sensors"][0]["name"] == "right_gel"
        frame = ws.next_binary(name="right_gel", timeout_s=60)
        assert frame.arrows.shape == (63, 7)
        sensors = wait_for(lambda: (s := httpx.get(f"{srv.url}/api/state").json()["sensors"])
                           ["right_gel"]["frames"] >= 19 and s)
        assert sensors["right_gel"]["marker_count"] == 63
