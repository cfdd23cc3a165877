"""MCAP episodes -> zarr format 2 in the diffusion_policy ReplayBuffer layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr

from tactar.export import ExportConfig, export_zarr, timeline_ns
from tactar.geometry import quat_from_axis_angle, quat_to_matrix, rotation_6d
from tactar.tactile import load_pca_for
from tests.record.record_helpers import COMMAND_LEAD_M, arm_position, tracked_frames, write_episode


@pytest.fixture(scope="module")
def two_episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("rec")
    write_episode(folder, seconds=2.0, label="success")
    write_episode(
        folder, seconds=1.5, label="failure", t0_ns=20_000_000_000, camera_gap_s=(0.5, 1.0)
    )
    return folder


@pytest.fixture(scope="module")
def exported(two_episodes: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("out") / "data.zarr"
    return out, export_zarr(two_episodes, out, ExportConfig(progress=False))


def test_replay_buffer_layout_in_zarr_format_2(exported) -> None:
    out, report = exported
    assert json.loads((out / "data" / "timestamp" / ".zarray").read_text())["zarr_format"] == 2
    assert json.loads((out / "meta" / "episode_ends" / ".zarray").read_text())["dtype"] == "<i8"
    root = zarr.open_group(str(out), mode="r", zarr_format=2)
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64 and list(ends) == [report.episodes[0].steps, report.total_steps]
    lengths = {key: root[f"data/{key}"].shape[0] for key in root["data"].array_keys()}
    assert set(lengths.values()) == {int(ends[-1])}
    expected = {
        "main_robot_tcp_pose": (9,),
        "main_robot_tcp_wrench": (6,),
        "main_robot_gripper_width": (1,),
        "main_robot_gripper_force": (1,),
        "main_target_tcp_pose": (9,),
        "main_target_gripper_width": (1,),
        "action": (10,),
        "left_marker_offset": (63, 2),
        "left_marker_valid": (63,),
        "left_marker_offset_emb": (15,),
        "wrist_img": (240, 320, 3),
        "timestamp": (),
    }
    assert {k: root[f"data/{k}"].shape[1:] for k in lengths} == expected
    assert root["data/wrist_img"].dtype == np.uint8 and root["data/timestamp"].dtype == np.float64
    assert root["data/wrist_img"].attrs["color"] == "rgb"
    assert root.attrs["rate_hz"] == 24.0 and len(root.attrs["episodes"]) == 2


def test_timeline_is_24_hz_by_timestamp(exported) -> None:
    out, report = exported
    root = zarr.open_group(str(out), mode="r")
    ts = root["data/timestamp"][:]
    first = ts[: report.episodes[0].steps]
    np.testing.assert_allclose(np.diff(first), 1 / 24, atol=1e-9)
    assert first[0] == pytest.approx(report.episodes[0].start_s)


def test_poses_are_interpolated_and_action_is_the_command(exported) -> None:
    out, _ = exported
    root = zarr.open_group(str(out), mode="r")
    t_ns = np.round(root["data/timestamp"][:] * 1e9).astype(np.int64)
    pose = root["data/main_robot_tcp_pose"][:]
    np.testing.assert_allclose(pose[:, :3], arm_position(t_ns), atol=2e-6)  # float32
    r6 = rotation_6d(quat_to_matrix(quat_from_axis_angle(np.array([0, 0, 1.0]), 0.2)))
    np.testing.assert_allclose(pose[:, 3:], np.broadcast_to(r6, (len(pose), 6)), atol=1e-6)
    action = root["data/action"][:]
    # the commanded target (held since its send time), not the next measured state
    cmd_times = (t_ns - 5_000_000_000) // (1e9 / 120)
    lead = action[:, :3] - arm_position(5_000_000_000 + np.round(cmd_times * 1e9 / 120))
    np.testing.assert_allclose(lead, np.broadcast_to(COMMAND_LEAD_M, lead.shape), atol=5e-6)
    np.testing.assert_allclose(action[:, 9], 0.025, atol=1e-7)
    np.testing.assert_allclose(root["data/main_robot_gripper_width"][:, 0], 0.03, atol=1e-7)


def test_images_take_the_nearest_frame(exported) -> None:
    out, report = exported
    root = zarr.open_group(str(out), mode="r")
    imgs = root["data/wrist_img"]
    ts = root["data/timestamp"][:]
    for k in (0, 7, 20, report.episodes[0].steps - 1):
        cam_t = 5.0 + 5e-3 + np.arange(60) / 30.0  # camera capture times of episode 1
        j = int(np.argmin(np.abs(cam_t - ts[k])))
        assert abs(float(imgs[k].mean()) - (j * 7) % 250) < 3.0


def test_tactile_offsets_and_pca_embedding(exported) -> None:
    out, _ = exported
    root = zarr.open_group(str(out), mode="r")
    flow = root["data/left_marker_offset"][:]
    frames, _ = tracked_frames()
    ts = root["data/timestamp"][:]
    n1 = int(root["meta/episode_ends"][0])
    # episode 1: tactile frame j captured at 5 s + 2 ms + j / 30 s, flow = tracked frame j % 30
    t_mk = 5.0 + 2e-3 + np.arange(60) / 30.0
    known = np.stack([frames[j % 30].flow_px for j in range(60)])
    for k in (3, 17, n1 - 2):
        j = int(np.searchsorted(t_mk, ts[k], side="right")) - 1
        w = (ts[k] - t_mk[j]) / (t_mk[j + 1] - t_mk[j])
        np.testing.assert_allclose(flow[k], (1 - w) * known[j] + w * known[j + 1], atol=1e-3)
    emb = root["data/left_marker_offset_emb"][:]
    np.testing.assert_allclose(emb, load_pca_for("gelsight-mini").transform(flow), atol=1e-3)
    assert root["data/left_marker_valid"][:].all()
    # the projection itself travels with the data: a policy applies it to live flow
    pca = root["meta/pca/left"]
    assert pca.attrs["profile"] == "gelsight-mini" and pca.attrs["markers"] == flow.shape[1]
    live = (flow.reshape(len(flow), -1) - pca["mean"][:]) @ pca["components"][:].T
    np.testing.assert_allclose(live, emb, atol=1e-3)


def test_gaps_are_reported_per_episode(exported) -> None:
    _, report = exported
    first, second = report.episodes
    cam = {g["stream"]: g for g in second.gaps}["camera/wrist"]
    assert cam["gaps"] == 1 and cam["max_gap_s"] > 0.5 and cam["steps_in_gaps"] >= 10
    assert all(g["gaps"] == 0 for g in first.gaps)
    assert second.label == "failure" and first.label == "success"


def test_episode_and_label_filters(two_episodes: Path, tmp_path: Path) -> None:
    r = export_zarr(two_episodes, tmp_path / "a.zarr", ExportConfig(episodes="1", progress=False))
    assert [e.label for e in r.episodes] == ["failure"]
    r = export_zarr(
        two_episodes,
        tmp_path / "b.zarr",
        ExportConfig(labels=("success",), image_size_hw=(96, 128), align="nearest", progress=False),
    )
    assert [e.label for e in r.episodes] == ["success"]
    assert r.keys["wrist_img"][0][1:] == (96, 128, 3)


def test_timeline_helper() -> None:
    q = timeline_ns(0, 1_000_000_000, 24.0)
    assert len(q) == 25 and q[-1] == 1_000_000_000 and q.dtype == np.int64
