"""Cameras and the ``tactar sim`` command line."""

from __future__ import annotations

import json
import subprocess
import sys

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
