"""Cameras and the ``tactar sim`` command line."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from tactar.camera import FrameSource
from tactar.sim import BIMANUAL, SceneSpec, SimCamera, SimRobot


def test_wrist_camera_renders_frames_at_its_rate() -> None:
    robot = SimRobot()
    robot.connect()
    with SimCamera(robot, "main/wrist", width=160, height=120, fps=10.0) as cam:
        assert isinstance(cam, FrameSource)
        first = cam.read()
        robot.step(1.0)
        frames = []
        while (f := cam.read()) is not None and f.index > first.index and len(frames) < 20:
            frames.append(f)
            if f.index >= cam.frame_count - 1:
                break
        assert 10 <= cam.frame_count <= 13
        img = frames[-1].image
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8
        assert img.std() > 5.0  # not a blank frame: the table and fingers are in view
        assert frames[-1].time_ns > first.time_ns


def test_bimanual_scene_has_an_external_camera() -> None:
    robot = SimRobot(SceneSpec(arms=BIMANUAL, external_camera=True))
    with SimCamera(robot, "external", width=160, height=120) as cam:
        assert cam.read().image.mean() > 10.0
    with pytest.raises(KeyError, match="cameras"):
        SimCamera(robot, "nowhere")


def _tactar(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tactar", *args], capture_output=True, text=True, timeout=120
    )


def test_cli_run_prints_one_json_object_last() -> None:
    p = _tactar("sim", "run", "--task", "peel", "--seconds", "0.5", "--json", "--seed", "3")
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    for key in ("score", "real_time_factor", "max_contact_force_n", "tactile_frames"):
        assert key in summary
    frames = summary["tactile_frames"]
    assert set(frames) == {"main/gelsight-mini", "main/mctac-5x5"}
    assert abs(frames["main/gelsight-mini"] - 0.5 * 25) <= 1  # the sensors' own rates
    assert abs(frames["main/mctac-5x5"] - 0.5 * 30) <= 1
    assert abs(summary["camera_frames"]["main/wrist"] - 0.5 * 10) <= 1
    assert summary["score"] == 0.0 and summary["sim_seconds"] == pytest.approx(0.5, abs=0.008)


def test_cli_rejects_bad_input_with_a_readable_error() -> None:
    p = _tactar("sim", "run", "--task", "peel", "--variation", "sometimes", "--seconds", "0.1")
    assert p.returncode == 2
    assert "before-contact" in p.stderr


def test_cameras_and_pads_stream_while_running_in_real_time() -> None:
    from tactar.sim import SimTactileSensor

    robot = SimRobot()
    cam = SimCamera(robot, "main/wrist", width=160, height=120, fps=10.0)
    pad = SimTactileSensor(robot, "main", "a")
    with cam, pad.source() as tactile:
        robot.start()
        try:
            frames = [cam.read() for _ in range(3)]
            pads = [tactile.read() for _ in range(3)]
        finally:
            robot.close()
    assert all(f is not None for f in frames + pads)
    assert [f.index for f in frames] == sorted({f.index for f in frames})  # new frames only
    assert frames[-1].time_ns > frames[0].time_ns
    assert pads[-1].image.shape == (240, 320, 3)


def test_a_slow_camera_render_holds_up_neither_physics_nor_commands() -> None:
    """Rendering happens on the reader's thread from a copy of the state: a render that
    takes as long as it likes (here: until the test lets it finish) never blocks the
    physics thread or the robot's commands."""
    from tactar.geometry import Transform

    robot = SimRobot()
    cam = SimCamera(robot, "main/wrist", width=160, height=120, fps=30.0)
    release = threading.Event()
    render = cam._render

    def slow_render(pose):  # type: ignore[no-untyped-def]
        release.wait(10.0)
        return render(pose)

    cam._render = slow_render  # type: ignore[method-assign]
    frames: list[object] = []

    def read_then_close() -> None:  # a camera is read and closed on one thread
        frames.append(cam.read())
        cam.close()

    cam.open()
    robot.start()
    try:
        reader = threading.Thread(target=read_then_close, daemon=True)
        reader.start()
        t_sim0, t0 = robot.time_s, time.monotonic()
        time.sleep(0.6)
        state = robot.get_state("main")
        accepted = robot.set_tcp_target("main", Transform(
            position=state.T_world_tcp.position + [0.0, 0.0, 0.01],
            quat_wxyz=state.T_world_tcp.quat_wxyz))
        sim_advance = robot.time_s - t_sim0
        wall = time.monotonic() - t0
        still_rendering = reader.is_alive()
        release.set()
        reader.join(timeout=10)
    finally:
        release.set()
        robot.close()
    assert still_rendering
    assert accepted is not None
    assert sim_advance > 0.5 * wall  # the physics kept running while the camera rendered
    assert frames and frames[0] is not None


def test_commands_and_state_do_not_wait_for_a_physics_step() -> None:
    """While the real-time thread runs, set_tcp_target / get_state / hold return even
    when the physics holds its lock for long (a slow step on a loaded machine)."""
    robot = SimRobot()
    robot.start()
    try:
        time.sleep(0.05)
        done: list[str] = []

        def commands() -> None:
            st = robot.get_state("main")
            robot.set_tcp_target("main", st.T_world_tcp)
            robot.joint_state("main")
            robot.hold("main")
            done.append("ok")

        with robot.lock:  # the physics cannot step now
            worker = threading.Thread(target=commands, daemon=True)
            worker.start()
            worker.join(timeout=2.0)
            returned = not worker.is_alive()
        worker.join(timeout=5.0)
    finally:
        robot.close()
    assert returned and done == ["ok"]
