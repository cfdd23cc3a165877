"""Training windows from a real export: frames, alignment, normalisation, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from tactar.errors import InputError
from tactar.geometry import quat_from_rotvec, quat_to_matrix, rotation_6d
from tactar.policy import Normalizer, WindowSpec, to_absolute, to_relative
from tactar.policy._data import choose_features, load_replay, raw_windows


def _random_pose9(rng: np.random.Generator, n: int) -> np.ndarray:
    R = np.stack([quat_to_matrix(quat_from_rotvec(rng.normal(size=3))) for _ in range(n)])
    return np.concatenate([rng.normal(size=(n, 3)), rotation_6d(R)], axis=1).astype(np.float32)


def test_relative_poses_round_trip_and_the_base_is_identity() -> None:
    rng = np.random.default_rng(0)
    poses, base = _random_pose9(rng, 50), _random_pose9(rng, 1)
    rel = to_relative(poses, base)
    np.testing.assert_allclose(to_absolute(rel, base), poses, atol=1e-5)
    ident = to_relative(base, base)[0]
    np.testing.assert_allclose(ident, [0, 0, 0, 1, 0, 0, 0, 1, 0], atol=1e-6)
    # a point 1 cm along the base's own x axis is (0.01, 0, 0) relative to it
    ahead = base.copy()
    R = np.stack([base[0, 3:6], base[0, 6:9], np.cross(base[0, 3:6], base[0, 6:9])], axis=1)
    ahead[0, :3] += 0.01 * R[:, 0]
    np.testing.assert_allclose(to_relative(ahead, base)[0, :3], [0.01, 0, 0], atol=1e-6)


def test_normalizer_maps_to_unit_range_and_back() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 4)).astype(np.float32) * [1, 10, 0.001, 0]
    norm = Normalizer.fit(x)
    y = norm(x)
    assert y[:, :3].min() == pytest.approx(-1, abs=1e-5) and y[:, :3].max() == pytest.approx(1)
    assert np.all(y[:, 3] == 0)  # a constant dimension is centred, not blown up
    np.testing.assert_allclose(norm.inverse(y), x, atol=1e-5)
    again = Normalizer.from_dict(norm.to_dict())
    np.testing.assert_array_equal(again(x), y)


def test_windows_of_a_real_export(wipe_zarr: Path) -> None:
    replay = load_replay(wipe_zarr)
    assert replay.episodes == 3 and set(replay.pcas) == {"main_gelsight_mini", "main_mctac_5x5"}
    f = choose_features(set(replay.data), rate_hz=replay.rate_hz)
    assert f.arms == ("main",) and f.action_dim == 10
    assert f.feedback == ("main_gelsight_mini_marker_offset_emb",
                          "main_mctac_5x5_marker_offset_emb")
    spec = WindowSpec(obs_steps=2, obs_stride=2, horizon=16, relative_obs=True)
    w = raw_windows(replay, f, spec)
    n = int(replay.episode_ends[-1])
    assert len(w) == n and w.actions.shape == (n, 16, 10) and w.feedback.shape == (n, 16, 30)
    # the last observation is the base frame: its relative pose is the identity
    np.testing.assert_allclose(w.proprio[:, -1, :9], np.tile([0, 0, 0, 1, 0, 0, 0, 1, 0], (n, 1)),
                               atol=1e-5)
    # window t of episode 2: actions are the commanded poses t..t+15 seen from the TCP at t
    start = int(replay.episode_ends[0])
    t = 40
    cmd = replay.data["main_target_tcp_pose"][start + t:start + t + 16]
    tcp = replay.data["main_robot_tcp_pose"][start + t]
    np.testing.assert_allclose(to_absolute(w.actions[start + t, :, :9], tcp[None]), cmd,
                               atol=1e-5)
    width = replay.data["main_target_gripper_width"][start + t:start + t + 16, 0]
    np.testing.assert_allclose(w.actions[start + t, :, 9], width)
    # feedback rows are the tactile embedding at the action steps
    emb = replay.data["main_gelsight_mini_marker_offset_emb"][start + t:start + t + 16]
    np.testing.assert_allclose(w.feedback[start + t, :, :15], emb)
    # without cameras the observed poses stay in the world frame by default (where the arm is)
    absolute = raw_windows(replay, f, WindowSpec(obs_steps=2, obs_stride=2, horizon=16))
    np.testing.assert_allclose(absolute.proprio[start + t, :, :9],
                               replay.data["main_robot_tcp_pose"][[start + t - 2, start + t]])
    np.testing.assert_array_equal(absolute.actions, w.actions)
    # at an episode's end the chunk repeats the last row instead of running into the next
    last = int(replay.episode_ends[1]) - 1
    np.testing.assert_allclose(w.feedback[last], np.repeat(w.feedback[last, :1], 16, axis=0))


def test_force_feedback_and_missing_keys(wipe_zarr: Path, tmp_path: Path) -> None:
    replay = load_replay(wipe_zarr)
    f = choose_features(set(replay.data), rate_hz=24.0, feedback="force")
    assert f.feedback == ("main_robot_tcp_wrench",)
    with pytest.raises(InputError, match="unknown feedback"):
        choose_features(set(replay.data), rate_hz=24.0, feedback="smell")
    keys = set(replay.data) - {"main_target_tcp_pose"}
    with pytest.raises(InputError, match="main_target_tcp_pose"):
        choose_features(keys, rate_hz=24.0)
    with pytest.raises(InputError, match="no such dataset"):
        load_replay(tmp_path / "nope.zarr")
    zarr.open_group(str(tmp_path / "empty.zarr"), mode="w", zarr_format=2)
    with pytest.raises(InputError, match="not a tactar zarr export"):
        load_replay(tmp_path / "empty.zarr")


def test_actions_anchored_at_a_tracked_object(wipe_zarr: Path, tmp_path: Path) -> None:
    """Anchored at the vase, a chunk is the commanded poses seen from the vase at ``t``; the
    same numbers wherever the vase stood, and back in the world through the same base."""
    from tactar.errors import ConfigError
    from tactar.policy import TrainConfig, train_rdp
    from tactar.policy._data import action_base, action_to_targets

    replay = load_replay(wipe_zarr)
    f = choose_features(set(replay.data), rate_hz=replay.rate_hz)
    assert "vase" in f.objects
    spec = WindowSpec(obs_steps=2, obs_stride=2, horizon=16, anchor="vase")
    w = raw_windows(replay, f, spec)
    start, t = int(replay.episode_ends[0]), 30
    vase = replay.data["vase_object_pose"][start + t]
    cmd = replay.data["main_target_tcp_pose"][start + t:start + t + 16]
    np.testing.assert_allclose(to_absolute(w.actions[start + t, :, :9], vase[None]), cmd,
                               atol=1e-5)
    # the observed TCP poses are in the same frame: the first target is close to the last one
    tcp = replay.data["main_robot_tcp_pose"][[start + t - 2, start + t]]
    np.testing.assert_allclose(to_absolute(w.proprio[start + t, :, :9], vase[None]), tcp,
                               atol=1e-5)
    tcp_anchored = raw_windows(replay, f, WindowSpec(obs_steps=2, obs_stride=2, horizon=16))
    assert not np.allclose(w.actions[start + t, :, :3], tcp_anchored.actions[start + t, :, :3])
    # the live side: the base of one observation is the vase's pose for every arm
    values = {k: v[start + t] for k, v in replay.data.items()}
    base = action_base(values, f, "vase")
    np.testing.assert_array_equal(base["main"], vase)
    targets = action_to_targets(w.actions[start + t, 0], base, f, relative=True)
    np.testing.assert_allclose(targets["main"][0], cmd[0], atol=1e-5)
    # an object the data does not track: one clear error, before any training
    with pytest.raises(InputError, match=r"anchored at 'teapot'.*object poses"):
        raw_windows(replay, f, WindowSpec(horizon=16, anchor="teapot"))
    run = tmp_path / "run"
    with pytest.raises(InputError, match="teapot"):
        train_rdp(TrainConfig(dataset=wipe_zarr, out_dir=run, tokenizer_epochs=1,
                              diffusion_epochs=1, window=WindowSpec(anchor="teapot")))
    with pytest.raises(ConfigError, match="relative trajectory"):
        train_rdp(TrainConfig(dataset=wipe_zarr, out_dir=run, tokenizer_epochs=1,
                              diffusion_epochs=1,
                              window=WindowSpec(relative=False, anchor="vase")))
    assert not run.exists()


def test_actions_anchored_at_an_object_only_near_it(wipe_zarr: Path) -> None:
    """With ``anchor_within``, a window's chunk is in the vase's frame where the arm is within
    the distance of the vase at its last observation and in the TCP's frame elsewhere (the
    grasp on the eraser's pedestal); which of the two, and the arm's pose in the vase's
    frame, are observed; the live base switches the same way."""
    from tactar.policy._data import action_base, action_to_targets

    replay = load_replay(wipe_zarr)
    f = choose_features(set(replay.data), rate_hz=replay.rate_hz)
    tcp = replay.data["main_robot_tcp_pose"][:]
    vase = replay.data["vase_object_pose"][:]
    cmd = replay.data["main_target_tcp_pose"][:]
    distance = np.linalg.norm(tcp[:, :3] - vase[:, :3], axis=1)
    within = float(np.median(distance))  # both kinds of window in the data
    plain = raw_windows(replay, f, WindowSpec(obs_steps=2, obs_stride=2, horizon=16))
    w = raw_windows(replay, f, WindowSpec(obs_steps=2, obs_stride=2, horizon=16,
                                          anchor="vase", anchor_within=within))
    ends = np.asarray(replay.episode_ends)
    checked = {True: 0, False: 0}
    for row in range(0, int(ends[0]) - 16, 5):
        near = bool(distance[row] < within)
        base = vase[row] if near else tcp[row]
        np.testing.assert_allclose(to_absolute(w.actions[row, :, :9], base[None]),
                                   cmd[row:row + 16], atol=1e-5)
        # observed: the TCP pose in the vase's frame and the flag, then what a plain window has
        last = w.proprio[row, -1]
        np.testing.assert_allclose(to_absolute(last[None, :9], vase[row][None])[0], tcp[row],
                                   atol=1e-5)
        assert last[9] == float(near)
        np.testing.assert_allclose(last[10:], plain.proprio[row, -1], atol=1e-6)
        values = {k: v[row] for k, v in replay.data.items()}
        live = action_base(values, f, "vase", within=within)
        np.testing.assert_array_equal(live["main"], base)
        target = action_to_targets(w.actions[row, 0], live, f, relative=True)["main"][0]
        np.testing.assert_allclose(target, cmd[row], atol=1e-5)
        checked[near] += 1
    assert checked[True] > 3 and checked[False] > 3
    for bad in ({"anchor_within": 0.1}, {"anchor": "vase", "anchor_within": 0.0}):
        with pytest.raises(InputError, match="anchor_within"):
            WindowSpec(**bad)  # type: ignore[arg-type]
