"""End to end with the real simulator: the page's uplink moves the simulated arm."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from tactar.server import ServerThread, build_rig
from tests.server.server_doubles import TOKEN, WsClient, hello, make_settings, wait_for, xr_frame

pytest.importorskip("mujoco")


@pytest.fixture
def sim_server(tmp_path: Path):
    settings = make_settings(tmp_path, sim=True, sim_cameras=False)
    with ServerThread(settings, rig=build_rig(settings)) as srv:
        yield srv


def tcp(srv: ServerThread) -> np.ndarray:
    return np.array(httpx.get(f"{srv.url}/api/state").json()["arms"]["main"]["tcp"]["position"])


def test_clutch_moves_the_simulated_tcp_and_arrows_stream(sim_server: ServerThread) -> None:
    T0=time.time()
    start = tcp(sim_server)
    with WsClient(f"{sim_server.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        print("T", round(time.time()-T0,2), 'ws.send(hello())')
        welcome = ws.next_json("welcome")
        print("T", round(time.time()-T0,2), 'welcome = ws.next_json("welcom')
        assert {s["name"] for s in welcome["sensors"]} >= {"main/gelsight-mini", "main/wrench"}
        print("T", round(time.time()-T0,2), 'assert {s["name"] for s in wel')
        assert ws.next_binary(name="main/gelsight-mini").arrows.shape == (63, 7)
        print("T", round(time.time()-T0,2), 'assert ws.next_binary(name="ma')
        ws.send(xr_frame(0))
        print("T", round(time.time()-T0,2), 'ws.send(xr_frame(0))')
        ws.send(xr_frame(1, grip=True))
        print("T", round(time.time()-T0,2), 'ws.send(xr_frame(1, grip=True)')
        # engaging does not move the arm
        time.sleep(0.1)
        print("T", round(time.time()-T0,2), 'time.sleep(0.1)')
        np.testing.assert_allclose(tcp(sim_server), start, atol=1e-3)
        print("T", round(time.time()-T0,2), 'np.testing.assert_allclose(tcp')
        # hand 4 cm forward in XR (-z): the TCP follows towards robot +x
        seq = 2
        print("T", round(time.time()-T0,2), 'seq = 2')
        for k in range(1, 121):
            z = -0.3 - 0.04 * min(1.0, k / 60)
            ws.send(xr_frame(seq, grip=True).replace("1.0, -0.3]", f"1.0, {z}]"))
            seq += 1
            time.sleep(1 / 120)
        moved = tcp(sim_server) - start
        print("T", round(time.time()-T0,2), 'moved = tcp(sim_server) - star')
        assert moved[0] > 0.03 and abs(moved[1]) < 0.01 and abs(moved[2]) < 0.01
        print("T", round(time.time()-T0,2), 'assert moved[0] > 0.03 and abs')
        # release: the arm holds where it is
        ws.send(xr_frame(seq))
        print("T", round(time.time()-T0,2), 'ws.send(xr_frame(seq))')
        ws.next_json("state", where=lambda m: not m["arms"]["main"]["engaged"])
        print("T", round(time.time()-T0,2), 'ws.next_json("state", where=la')
        p1 = tcp(sim_server)
        print("T", round(time.time()-T0,2), 'p1 = tcp(sim_server)')
        time.sleep(0.3)
        print("T", round(time.time()-T0,2), 'time.sleep(0.3)')
        np.testing.assert_allclose(tcp(sim_server), p1, atol=2e-3)
        print("T", round(time.time()-T0,2), 'np.testing.assert_allclose(tcp')


def test_client_vanishing_mid_clutch_holds_the_simulated_arm(sim_server: ServerThread) -> None:
    ws = WsClient(f"{sim_server.ws_url}?token={TOKEN}")
    ws.send(hello())
    ws.next_json("welcome")
    ws.send(xr_frame(0))
    for seq in range(1, 30):
        ws.send(xr_frame(seq, grip=True, dx=0.0005 * seq))
        time.sleep(1 / 120)
    ws.ws.socket.close()
    wait_for(lambda: httpx.get(f"{sim_server.url}/api/state").json()["controller_id"] is None)
    state = httpx.get(f"{sim_server.url}/api/state").json()["arms"]["main"]
    assert state["engaged"] is False and state["holding"] is True
    p1 = tcp(sim_server)
    time.sleep(0.3)
    np.testing.assert_allclose(tcp(sim_server), p1, atol=2e-3)
