"""The live preview against the real server (simulated rig), driving our real recorder."""

from __future__ import annotations

import socket
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from tests.server.server_doubles import TOKEN, make_settings, wait_for

pytest.importorskip("mujoco")

_wait = partial(wait_for, timeout_s=20.0)  # raises TimeoutError when not reached


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_preview_watches_the_server_and_its_buttons_drive_the_recorder(tmp_path: Path) -> None:
    import viser

    from tactar.preview import LivePreview
    from tactar.record import Recorder, RecorderConfig, load_episode
    from tactar.server import ServerThread, build_rig

    settings = make_settings(tmp_path, sim=True, sim_cameras=False)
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
                # the twin: the server's scene, posed by its twin stream
                assert _wait(lambda: live.twin_updates >= 1)  # a still arm: the newest frame
                assert live.twin is not None
                names = [b.name for b in live.twin.scene.bodies]
                assert "main/hand" in names and any(n.startswith("main/link") for n in names)
                hand = live.twin.body_position("main/hand")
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
