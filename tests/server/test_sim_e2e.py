"""End to end with the real simulator: the page's uplink moves the simulated arm."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np
import pytest

from tactar.server import ServerThread, build_rig
from tests.server.server_doubles import (
    TOKEN,
    WsClient,
    arm_state,
    hello,
    make_settings,
    server_state,
    tcp_position,
    wait_for,
    xr_frame,
)

pytest.importorskip("mujoco")


@pytest.fixture
def sim_server(tmp_path: Path):
    settings = make_settings(tmp_path, sim=True, sim_cameras=False)
    with ServerThread(settings, rig=build_rig(settings)) as srv:
        yield srv


def stroke(ws: WsClient, srv: ServerThread, seq: int) -> tuple[np.ndarray, str, int]:
    """Release, press the grip, move the hand 3 cm forward, release; returns (TCP motion,
    fault). The state is read while released: a read between frames is silence."""
    ws.send(xr_frame(seq))
    seq += 1
    time.sleep(0.05)
    start = tcp_position(srv.url)
    ws.send(xr_frame(seq, grip=True))
    seq += 1
    for k in range(1, 61):
        z = -0.3 - 0.03 * min(1.0, k / 24)  # XR -z is forward; 0.15 m/s at 120 Hz
        ws.send(xr_frame(seq, grip=True).replace("1.0, -0.3]", f"1.0, {z}]"))
        seq += 1
        time.sleep(1 / 120)
    ws.send(xr_frame(seq).replace("1.0, -0.3]", "1.0, -0.33]"))  # let go where the hand is
    seq += 1
    ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
    time.sleep(0.1)  # the arm settles where it was let go
    return tcp_position(srv.url) - start, arm_state(srv.url)["fault"], seq


def test_clutch_moves_the_simulated_tcp_and_arrows_stream(sim_server: ServerThread) -> None:
    start = tcp_position(sim_server.url)
    with WsClient(f"{sim_server.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        welcome = ws.next_json("welcome")
        assert {s["name"] for s in welcome["sensors"]} >= {"main/gelsight-mini", "main/wrench"}
        assert ws.next_binary(name="main/gelsight-mini").arrows.shape == (63, 7)
        ws.send(xr_frame(0))
        ws.send(xr_frame(1, grip=True))
        # engaging does not move the arm
        time.sleep(0.1)
        np.testing.assert_allclose(tcp_position(sim_server.url), start, atol=1e-3)
        # hand 3 cm forward: the TCP follows towards robot +x. A machine so loaded that the
        # uplink stalls for 200 ms trips the deadman (correctly): then let it settle and try
        # the stroke again.
        seq = 2
        for _attempt in range(8):
            moved, fault, seq = stroke(ws, sim_server, seq)
            if not fault.startswith("deadman"):
                break
            ws.drain()
            time.sleep(0.5)
        assert fault == "", fault
        assert moved[0] > 0.025 and abs(moved[1]) < 0.005 and abs(moved[2]) < 0.005
        # release: the arm holds where it is
        ws.send(xr_frame(seq))
        ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
        p1 = tcp_position(sim_server.url)
        time.sleep(0.3)
        np.testing.assert_allclose(tcp_position(sim_server.url), p1, atol=2e-3)


def test_client_vanishing_mid_clutch_holds_the_simulated_arm(sim_server: ServerThread) -> None:
    ws = WsClient(f"{sim_server.ws_url}?token={TOKEN}")
    ws.send(hello())
    ws.next_json("welcome")
    ws.send(xr_frame(0))
    for seq in range(1, 30):
        ws.send(xr_frame(seq, grip=True, dx=0.0005 * seq))
        time.sleep(1 / 120)
    ws.ws.socket.close()
    wait_for(lambda: server_state(sim_server.url)["controller_id"] is None)
    state = arm_state(sim_server.url)
    assert state["engaged"] is False and state["holding"] is True
    p1 = tcp_position(sim_server.url)
    time.sleep(0.3)
    np.testing.assert_allclose(tcp_position(sim_server.url), p1, atol=2e-3)


def test_buttons_record_an_episode_of_the_simulated_session(sim_server: ServerThread,
                                                             tmp_path: Path) -> None:
    from tactar.record import load_episode

    with WsClient(f"{sim_server.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        ws.next_json("welcome")
        ws.send(xr_frame(0))
        ws.send(xr_frame(1, buttons={"primary": True}))  # A: start
        ev = ws.next_json("event", where=lambda m: m["name"] == "recording", timeout_s=30)
        assert ev["detail"]["state"] == "recording" and ev["detail"]["recorder"] == "mcap"
        seq = 2
        for k in range(60):  # clutch in, move 1 cm, trigger half
            ws.send(xr_frame(seq, grip=k > 0, dx=0.01 * min(1.0, k / 30), trigger=0.5))
            seq += 1
            time.sleep(1 / 120)
        ws.send(xr_frame(seq))
        ws.send(xr_frame(seq + 1, buttons={"primary": True}))  # A: stop
        ev = ws.next_json("event", where=lambda m: m["name"] == "recording"
                          and m["detail"]["state"] == "idle", timeout_s=60)
        assert ev["detail"]["saved"] == 1
    files = sorted((tmp_path / "recordings").glob("*.mcap"))
    assert len(files) == 1
    episode = load_episode(files[0], images=False)
    assert episode.complete
    assert "main" in episode.arms and "main" in episode.commands
    # one spelling for a pad whoever records it: the same names as `tactar record --sim`
    assert sorted(episode.markers) == ["main_gelsight_mini", "main_mctac_5x5"]
    assert sorted(episode.metadata["sensors"]) == ["main_gelsight_mini", "main_mctac_5x5"]
    assert "right" in episode.controllers


def test_finger_pad_arrows_ride_on_their_fingers(tmp_path: Path) -> None:
    """Each pad's arrows are drawn where its finger is, open or closed (the twin draws the
    fingers there), not at the profile's nominal opening."""
    settings = make_settings(tmp_path, sim=True, sim_cameras=False)
    rig = build_rig(settings)
    robot = rig.robot
    pads = {"main/gelsight-mini": "main/gel_a", "main/mctac-5x5": "main/gel_b"}

    def offsets(ws: WsClient) -> dict[str, float]:
        """Arrow centroid minus gel surface, along the closing axis (TCP y), per pad (m)."""
        ws.drain()
        out = {}
        for name, site in pads.items():
            frame = ws.next_binary(name=name)
            with robot.lock:
                st = robot.get_state("main")
                at = robot.data.site_xpos[robot.model.site(site).id]
                gel = st.T_world_tcp.inverse().apply(at)
            out[name] = float(frame.arrows[:, 1].mean() - gel[1])
        return out

    with ServerThread(settings, rig=rig) as srv, \
            WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        ws.next_json("welcome")
        open_ = offsets(ws)
        seq = 0
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:  # trigger held: the fingers close on nothing
            ws.send(xr_frame(seq, grip=True, trigger=1.0))
            seq += 1
            time.sleep(1 / 60)
        assert arm_state(srv.url)["gripper_width_m"] < 0.01
        closed = offsets(ws)
    # within the arrows' 1 mm lift off the gel, open (80 mm) and closed alike
    for name in pads:
        assert abs(open_[name]) < 2e-3 and abs(closed[name]) < 2e-3, (name, open_, closed)


def test_twin_frames_flow_while_bodies_move_and_a_new_client_gets_the_newest(
        sim_server: ServerThread) -> None:
    def twin_frames(ws: WsClient, seconds: float, send=None) -> list:
        frames, seq, deadline = [], 0, time.monotonic() + seconds
        while time.monotonic() < deadline:
            if send is not None:
                ws.send(send(seq))
                seq += 1
            with contextlib.suppress(TimeoutError):
                frames.append(ws.next_binary(name="twin", timeout_s=1 / 60))
        return frames

    with WsClient(f"{sim_server.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        welcome = ws.next_json("welcome")
        scene = ws.next_json("scene")
        assert welcome["twin"] is True and scene["moving"]
        first = ws.next_binary(name="twin")  # where the bodies are now, right after the scene
        assert first.twin.shape == (len(scene["moving"]), 7)
        assert first.visible.shape == (len(scene["elements"]),)
        time.sleep(0.5)
        ws.drain()
        still = twin_frames(ws, 1.0)
        # grip held, the hand 5 cm forward: the arm moves and its poses stream
        moving = twin_frames(ws, 1.0, lambda k: xr_frame(k, grip=k > 0,  # press, then hold
                                                          dx=0.05 * min(1, k / 40)))
    assert len(still) <= 2, len(still)  # nothing moves: (almost) nothing is sent
    assert len(moving) >= 20, len(moving)
    hand = [b["name"] for b in scene["bodies"]].index("main/hand")
    row = scene["moving"].index(hand)
    assert np.linalg.norm(moving[-1].twin[row, :3] - first.twin[row, :3]) > 0.02
