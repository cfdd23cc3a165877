"""The real server over a real socket: health, state contract, page, control."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import numpy as np

from tactar.server import ServerThread
from tactar.server import protocol as p
from tests.server.server_doubles import TOKEN, ManualFeed, WsClient, hello, xr_frame
from tests.teleop.teleop_doubles import TCP_HOME, RecordingRobot


def test_health_and_state_contract(http: httpx.Client) -> None:
    assert http.get("/api/health").status_code == 200
    state = http.get("/api/state").json()
    main = state["arms"]["main"]
    assert main["tcp"]["position"] == TCP_HOME.position.tolist()
    assert main["tcp"]["quaternion_wxyz"] == TCP_HOME.quat_wxyz.tolist()
    assert isinstance(main["gripper_width_m"], float) and main["engaged"] is False
    assert set(state["sensors"]) == {"main_gel", "main/wrench"}
    assert state["sensors"]["main_gel"]["marker_count"] == 63
    assert state["recording"]["state"] == "idle"


def test_page_and_assets_share_the_origin(http: httpx.Client) -> None:
    page = http.get("/")
    assert page.status_code == 200 and "tactar test page" in page.text
    assert http.get("/app.js").text.startswith("console.log")


def test_token_holder_controls_and_moves_the_arm(server: ServerThread,
                                                 robot: RecordingRobot) -> None:
    with WsClient(f"{server.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        welcome = ws.next_json("welcome")
        assert welcome["role"] == "control" and welcome["schema"] == p.SCHEMA_VERSION
        assert welcome["arms"][0]["name"] == "main" and welcome["arms"][0]["hand"] == "right"
        ws.send(xr_frame(0))
        ws.send(xr_frame(1, grip=True))
        # XR +x is robot -y: 6 mm right moves the TCP 6 mm towards -y (speed-limited steps)
        for seq in range(2, 200):
            ws.send(xr_frame(seq, dx=0.006, grip=True))
            time.sleep(1 / 120)
            if robot.targets and abs(robot.targets[-1][1].position[1] + 0.006) < 1e-9:
                break
        state = ws.next_json("state", where=lambda m: m["echo"] and m["echo"]["seq"] == seq)
        assert state["arms"]["main"]["engaged"] is True
        moved = robot.targets[-1][1]
        np.testing.assert_allclose(moved.position, TCP_HOME.position + [0, -0.006, 0], atol=1e-9)


def test_arrow_frames_arrive_as_binary(server: ServerThread, feed: ManualFeed) -> None:
    with WsClient(f"{server.ws_url}") as ws:
        ws.send(hello())
        assert ws.next_json("welcome")["role"] == "watch"
        t = feed.emit()
        frame = ws.next_binary(name="main_gel")
        assert frame.t_capture_ns == t and frame.arrows.shape == (63, 7)
        wrench = ws.next_binary(name="main/wrench")
        assert wrench.arrows.shape == (2, 7)


def test_single_controller_any_number_of_watchers(server: ServerThread) -> None:
    with WsClient(f"{server.ws_url}?token={TOKEN}") as a, \
            WsClient(f"{server.ws_url}?token={TOKEN}") as b, WsClient(server.ws_url) as c:
        a.send(hello())
        assert a.next_json("welcome")["role"] == "control"
        b.send(hello())
        wb = b.next_json("welcome")
        assert wb["role"] == "watch" and "take_control" in wb["reason"]
        c.send(hello())
        assert c.next_json("welcome")["role"] == "watch"
        # the controller's clutch is released: a token holder may take over
        b.send('{"type": "command", "name": "take_control"}')
        ev = b.next_json("event", where=lambda m: m["name"] == "control")
        assert ev["detail"]["controller_id"] == wb["client_id"]
        # a watcher without the token may not
        c.send('{"type": "command", "name": "take_control"}')
        assert c.next_json("error")["code"] == "control_denied"


def test_frames_right_after_hello_are_accepted(server: ServerThread, robot: RecordingRobot) -> None:
    with WsClient(f"{server.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        ws.send(xr_frame(0, trigger=0.5))  # no wait for the welcome
        ws.send('{"type": "ping", "t_client_ms": 3}')
        ws.next_json("pong")
        assert robot.gripper["main"] is not None and robot.gripper["main"].width_m == 0.04


def test_control_cannot_be_taken_while_the_clutch_is_held(server: ServerThread) -> None:
    with WsClient(f"{server.ws_url}?token={TOKEN}") as a, \
            WsClient(f"{server.ws_url}?token={TOKEN}") as b:
        a.send(hello())
        a.next_json("welcome")
        b.send(hello())
        b.next_json("welcome")
        a.send(xr_frame(0))
        a.send(xr_frame(1, grip=True))
        a.next_json("state", where=lambda m: m["arms"]["main"]["engaged"])
        b.send('{"type": "command", "name": "take_control"}')
        err = b.next_json("error")
        assert err["code"] == "control_denied" and "clutch" in err["message"]
        a.send('{"type": "command", "name": "release_control"}')
        ev = b.next_json("event", where=lambda m: m["name"] == "control")
        assert ev["detail"]["controller_id"] is None
        state = a.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
        assert state["controller_id"] is None


def test_the_repository_page_is_served_by_default(tmp_path: Path) -> None:
    from tactar.server import Rig, ServeSettings

    settings = ServeSettings(host="127.0.0.1", port=0, tls=False, token=TOKEN,
                             calibration_dir=tmp_path / "calibration")
    index = settings.resolved_web_dir() / "index.html"
    if not index.is_file():
        import pytest

        pytest.skip("web/index.html not written yet")
    with ServerThread(settings, rig=Rig(robot=RecordingRobot())) as srv:
        page = httpx.get(f"{srv.url}/?token={TOKEN}")
        assert page.status_code == 200 and page.text == index.read_text()


def test_bimanual_hands_drive_their_arms(tmp_path: Path) -> None:
    from tactar.server import Rig
    from tests.server.server_doubles import make_settings

    robot = RecordingRobot(("left", "right"))
    with ServerThread(make_settings(tmp_path), rig=Rig(robot=robot)) as srv, \
            WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        arms = {a["name"]: a["hand"] for a in ws.next_json("welcome")["arms"]}
        assert arms == {"left": "left", "right": "right"}
        for seq, grip in enumerate([False, True, True]):
            ws.send(xr_frame(seq, grip=grip, dx=0.001 * seq, hand="left"))
        ws.next_json("state", where=lambda m: m["echo"] and m["echo"]["seq"] == 2)
        state = httpx.get(f"{srv.url}/api/state").json()
        assert set(state["arms"]) == {"left", "right"}
        assert state["arms"]["left"]["engaged"] and not state["arms"]["right"]["engaged"]
        assert {arm for arm, _ in robot.targets} == {"left"}


def test_the_rest_api_is_typed_and_documented(http: httpx.Client) -> None:
    """/api/state parses with the same models the OpenAPI schema documents."""
    from tactar.server.rest import ApiState, Health

    state = ApiState.model_validate_json(http.get("/api/state").content)
    assert state.arms["main"].gripper_width_m >= 0 and state.control.alive
    assert Health.model_validate_json(http.get("/api/health").content).status == "ok"
    schema = http.get("/api/openapi.json").json()
    components = schema["components"]["schemas"]
    assert {"ApiState", "ArmView", "Health", "RigInfo"} <= set(components)
    assert "gripper_width_m" in components["ArmView"]["properties"]  # shared with `state`
    assert http.get("/docs", follow_redirects=True).status_code == 200
    protocol = http.get("/api/protocol").json()
    assert protocol["schema"] == p.SCHEMA_VERSION and protocol["arms"][0]["name"] == "main"
