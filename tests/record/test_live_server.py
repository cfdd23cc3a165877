"""The live preview against the real server (simulated rig), driving our real recorder."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

TOKEN = "record-test-token"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(predicate, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_preview_watches_the_server_and_its_buttons_drive_the_recorder(tmp_path: Path) -> None:
    import viser

    from tactar.preview import LivePreview
    from tactar.record import Recorder, RecorderConfig, load_episode
    from tactar.server import ServerThread, ServeSettings, build_rig

    web = tmp_path / "web"
    web.mkdir()
    (web / "index.html").write_text("<!doctype html><title>t</title>")
    settings = ServeSettings.model_validate(
        {
            "host": "127.0.0.1",
            "port": 0,
            "tls": False,
            "token": TOKEN,
            "web_dir": web,
            "calibration_dir": tmp_path / "calibration",
            "config_dir": tmp_path / "config",
            "sim": True,
            "sim_cameras": False,
        }
    )
    rig = build_rig(settings)
    rig.recorder = Recorder(RecorderConfig(out_dir=tmp_path / "rec", task="teleop", fsync=False))
    viewer = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        with ServerThread(settings, rig=rig) as srv:
            live = LivePreview(srv.url, viewer, token=TOKEN).start()
            try:
                assert _wait(lambda: live.states > 5 and "main" in live.arms), live.status.content
                tcp = np.asarray(live.arms["main"].tcp.position)
                import httpx

                api = httpx.get(f"{srv.url}/api/state").json()["arms"]["main"]["tcp"]["position"]
                np.testing.assert_allclose(tcp, api, atol=5e-3)  # XR -> world through calibration
                assert _wait(lambda: bool(live.arms["main"].arrow_sensors))
                # robot bodies from the MuJoCo model, posed by the server's joints
                assert _wait(lambda: live.joint_updates > 2)
                assert any(
                    n.startswith("main/link")
                    for n in (live.bodies.model.body(b).name for b in live.bodies.frames)
                )
                names, q = rig.robot.joint_state("main")
                live.bodies.set_joints(names, q)
                hand = live.bodies.body_position("main/hand")
                sim_hand = rig.robot.data.xpos[rig.robot.model.body("main/hand").id]
                np.testing.assert_allclose(hand, sim_hand, atol=5e-3)
                live.send({"type": "command", "name": "start_episode", "arm": None})
                assert _wait(lambda: rig.recorder.recording)
                rig.recorder.write_arm_state("main", rig.robot.get_state("main"))
                live.send({"type": "command", "name": "stop_episode", "arm": None})
                assert _wait(lambda: not rig.recorder.recording and len(rig.recorder.saved) == 1)
                assert _wait(lambda: "saved 1" in live.status.content)
            finally:
                live.close()
    finally:
        viewer.stop()
        rig.recorder.close()
    (path,) = rig.recorder.saved
    ep = load_episode(path)
    assert ep.complete and ep.task == "teleop" and len(ep.arms["main"].time_ns) == 1
