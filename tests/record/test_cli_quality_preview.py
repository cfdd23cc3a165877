"""The command line, the force-stability figure and the viser previews, on real files."""

from __future__ import annotations

import json
import socket
import subprocess
from pathlib import Path

import numpy as np
import pytest
import zarr

from tactar.geometry import Transform
from tactar.record import load_episode
from tactar.record._quality import force_stability, rolling_std
from tests.conftest import REPO, tactar_command
from tests.record.record_helpers import arm_force, arm_position, write_episode


def _run(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*tactar_command(), *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("rec")
    write_episode(d, seconds=2.0, task="peel", label="success")
    return d


def test_rolling_std_values() -> None:
    assert np.all(rolling_std(np.full(30, 4.0), 10)[9:] == 0.0)
    alt = np.tile([1.0, -1.0], 15)
    rs = rolling_std(alt, 10)
    assert np.isnan(rs[:9]).all() and np.allclose(rs[9:], 1.0)


def test_force_stability_of_a_recorded_episode(folder: Path) -> None:
    ep = load_episode(next(folder.glob("*.mcap")), images=False)
    stab = force_stability(ep)
    t_ns = (stab.time_s * 1e9).round().astype(np.int64) + int(ep.arms["main"].time_ns[0])
    np.testing.assert_allclose(stab.force_n, arm_force(t_ns), atol=1e-6)
    expected = rolling_std(arm_force(t_ns), 10)
    np.testing.assert_allclose(stab.rolling_std_n[9:], expected[9:], atol=1e-6)
    assert stab.contact_fraction == 1.0 and 0.3 < stab.mean_std_n < 2.0


def test_cli_list_show_export(folder: Path, tmp_path: Path) -> None:
    listed = _run("recordings", "list", str(folder))
    assert listed.returncode == 0, listed.stderr
    name = next(folder.glob("*.mcap")).name.removesuffix(".mcap")
    for text in (name, "peel", "success", "left", "cam:wrist", "2.0 s"):
        assert text in listed.stdout, text
    png = tmp_path / "force.png"
    shown = _run(
        "recordings", "show", str(next(folder.glob("*.mcap"))), "--plot", str(png), "--json"
    )
    assert shown.returncode == 0, shown.stderr
    facts = json.loads(shown.stdout)
    assert facts["task"] == "peel" and facts["label"] == "success"
    assert facts["force_rolling_std"]["window_steps"] == 10
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # without --plot the figure goes beside the episode, not into the working directory
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    episode = next(folder.glob("*.mcap"))
    assert _run("recordings", "show", str(episode), cwd=cwd).returncode == 0
    assert list(cwd.iterdir()) == []
    beside = episode.with_name(f"{name}_force_std.png")
    assert beside.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    beside.unlink()
    out = tmp_path / "x.zarr"
    exported = _run("export", str(folder), "--to", "zarr", "--out", str(out), "--no-progress")
    assert exported.returncode == 0, exported.stderr
    assert "no gaps" in exported.stdout and "data/wrist_img" in exported.stdout
    assert zarr.open_group(str(out), mode="r")["data/action"].shape[1] == 10
    again = _run("export", str(folder), "--out", str(out), "--no-progress")
    assert again.returncode == 2 and "exists" in again.stderr  # one line, exit code 2


def _in_process(*args: str):
    """The sub-commands of tactar.cli._record on a fresh app (errors stay exceptions)."""
    import typer
    from typer.testing import CliRunner

    from tactar.cli import _record

    app = typer.Typer()
    _record.register(app)
    return CliRunner().invoke(app, list(args))


def test_cli_errors_are_clear(folder: Path, tmp_path: Path) -> None:
    from tactar.errors import ConfigError
    from tactar.export import ExportError

    out = tmp_path / "x.zarr"
    out.mkdir()
    again = _in_process("export", str(folder), "--out", str(out), "--no-progress")
    assert isinstance(again.exception, ExportError) and "exists" in str(again.exception)
    lerobot = _in_process("export", str(folder), "--to", "lerobot", "--out", str(tmp_path / "l"))
    assert isinstance(lerobot.exception, ConfigError)
    assert "not supported yet" in str(lerobot.exception)
    empty = tmp_path / "empty"
    empty.mkdir()
    nothing = _in_process("export", str(empty), "--out", str(tmp_path / "e.zarr"))
    assert isinstance(nothing.exception, ExportError) and "no episodes" in str(nothing.exception)
    size = _in_process(
        "export", str(folder), "--out", str(tmp_path / "s.zarr"), "--image-size", "big"
    )
    assert isinstance(size.exception, ConfigError) and "240x320" in str(size.exception)
    live = _in_process("record", "--task", "wipe")
    assert isinstance(live.exception, ConfigError) and "tactar serve" in str(live.exception)
    label = _in_process("recordings", "label", str(next(folder.glob("*.mcap"))), "great")
    assert isinstance(label.exception, ConfigError) and "success" in str(label.exception)


def test_cli_record_sim_scripted_then_export(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    rec = _run(
        "record",
        "--sim",
        "--task",
        "wipe",
        "--scripted",
        "--episodes",
        "2",
        "--seconds",
        "1.0",
        "--out",
        str(out),
        "--json",
    )
    assert rec.returncode == 0, rec.stderr
    rows = json.loads(rec.stdout.strip().splitlines()[-1])
    assert len(rows) == 2 and all(r["dropped"] == 0 for r in rows)
    ep = load_episode(rows[0]["path"])
    assert ep.metadata["clock"] == "sim" and ep.metadata["source"] == "sim"
    cmd = ep.commands["main"]  # the expert's commands, not only the measured states
    assert np.isfinite(cmd.gripper_width_m[0]) and np.isfinite(cmd.position_m[:, 0]).sum() >= 5
    assert {"main_gelsight_mini", "main_mctac_5x5"} == set(ep.markers)
    assert "main_wrist" in ep.cameras
    assert ep.joints["main"].position.shape[1] == 9
    assert ep.end is not None and "score" in ep.end
    exported = _run("export", str(out), "--out", str(tmp_path / "sim.zarr"), "--no-progress")
    assert exported.returncode == 0, exported.stderr
    root = zarr.open_group(str(tmp_path / "sim.zarr"), mode="r")
    assert root["meta/episode_ends"].shape == (2,)
    assert root["data/main_mctac_5x5_marker_offset"].shape[1:] == (25, 2)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_playback_draws_the_recorded_state(folder: Path) -> None:
    import viser

    from tactar.preview import Playback

    ep = load_episode(next(folder.glob("*.mcap")), tactile_images=True)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        pb = Playback(ep, server)
        k = pb.show_time(1.0)
        assert pb.shown_index == k
        t = pb.times_ns[k]
        np.testing.assert_allclose(pb.arms["main"].tcp.position, arm_position(t), atol=2e-4)
        assert pb.arms["main"].arrow_sensors == ["left"]
        assert set(pb.images) == {"wrist", "left"}
        assert pb.arms["main"].target.visible
    finally:
        server.stop()


def test_playback_of_a_sim_episode_draws_the_robot_and_the_task(tmp_path: Path) -> None:
    import viser

    from tactar.preview import Playback
    from tactar.record._sim import SimRecordConfig, record_sim_episodes
    from tactar.schema import nearest_index

    (info,) = record_sim_episodes(
        SimRecordConfig(
            episodes=1, out_dir=tmp_path, seconds=0.5, cameras=False, tactile_images=False
        )
    )
    ep = load_episode(info.path)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        pb = Playback(ep, server)
        assert pb.twin is not None and len(pb.twin.frames) >= 10
        objects = pb.twin.object_names()
        assert set(ep.objects) <= set(objects) and ep.objects  # the task's objects are drawn
        pb.show(len(pb.times_ns) - 1)
        # the hand body follows the recorded joints: it sits just above the recorded TCP
        hand = pb.twin.body_position("main/hand")
        tcp = ep.arms["main"].position_m[-1]
        assert np.linalg.norm(hand - tcp) < 0.15
        # each object sits where it was recorded
        t = pb.times_ns[-1:]
        for name, track in ep.objects.items():
            i = int(nearest_index(track.time_ns, t)[0])
            np.testing.assert_allclose(pb.twin.body_position(name), track.position_m[i],
                                       atol=1e-6)
        # the view opens framed on the robot and the task, not at viser's default
        assert np.linalg.norm(np.asarray(server.initial_camera.look_at) - hand) < 1.0
    finally:
        server.stop()


def test_live_preview_applies_server_messages() -> None:
    """The preview reads the server's messages with the protocol's own models."""
    import viser

    from tactar.preview import LivePreview
    from tactar.server import protocol as p
    from tactar.tactile import ArrowField

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        live = LivePreview("http://127.0.0.1:1", server)
        T_xr_world = Transform(
            position=np.array([0.1, 1.0, -0.5]), quat_wxyz=np.array([0.5, -0.5, -0.5, 0.5])
        )
        live.handle(p.to_json(p.Welcome(
            client_id=1, role="watch", reason="", state_hz=60.0,
            arms=[p.ArmInfo(name="main", hand="right", mode="full", gripper_max_width_m=0.08)],
            sensors=[p.SensorInfo(name="gel", arm="main", kind="optical", rate_hz=30.0,
                                  marker_count=2)],
            cameras=[], T_xr_world=p.pose_to_wire(T_xr_world))))
        T_world_tcp = Transform(position=np.array([0.45, -0.1, 0.25]))
        live.handle(p.to_json(p.StateMsg(
            t_server_ns=1, controller_id=None,
            arms={"main": p.ArmStateMsg(T_xr_tcp=p.pose_to_wire(T_xr_world @ T_world_tcp),
                                        gripper_width_m=0.05, gripper_force_n=0.0,
                                        engaged=False, holding=True)},
            recording=p.RecordingStatus(state="recording", saved=2, elapsed_s=1.5))))
        np.testing.assert_allclose(live.arms["main"].tcp.position, T_world_tcp.position, atol=1e-9)
        assert "recording" in live.status.content
        arrows = np.arange(14, dtype=np.float32).reshape(2, 7) / 100
        live.handle(p.pack_arrows("gel", ArrowField(arrows[:, :3], arrows[:, 3:6], arrows[:, 6]),
                                  t_capture_ns=1, t_send_ns=2, index=3))
        assert live.arms["main"].arrow_sensors == ["gel"]
        # a policy's plan (tactar serve --policy) and the path the TCP took since
        plan_world = np.array([[0.45, -0.1, 0.25], [0.47, -0.1, 0.24], [0.5, -0.1, 0.22]])
        live.handle(p.to_json(p.PlanMsg(
            arm="main", index=3, age_ms=5.0, rate_hz=1.0,
            points_xr=[tuple(x) for x in T_xr_world.apply(plan_world)])))
        assert live.plans["main"] == 3
        np.testing.assert_allclose(live.plan_world["main"], plan_world, atol=1e-9)
        for x in (0.45, 0.46, 0.47):
            T = Transform(position=np.array([x, -0.1, 0.25]))
            live.handle(p.to_json(p.StateMsg(
                t_server_ns=2, controller_id=None,
                arms={"main": p.ArmStateMsg(T_xr_tcp=p.pose_to_wire(T_xr_world @ T),
                                            gripper_width_m=0.05, gripper_force_n=0.0,
                                            engaged=False, holding=False, driver="policy")},
                recording=p.RecordingStatus(state="idle"))))
        np.testing.assert_allclose(live.executed("main")[:, 0], [0.45, 0.46, 0.47], atol=1e-9)
    finally:
        server.stop()
