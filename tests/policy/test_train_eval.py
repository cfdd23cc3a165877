"""Training on a real export, the checkpoint file, and the policy driving the real simulator."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from tactar.errors import InputError
from tactar.policy import (
    CHECKPOINT_FORMAT,
    Observation,
    PolicyRunner,
    RDPPolicy,
    RunnerConfig,
    TrainResult,
    load_checkpoint,
)
from tactar.policy._data import load_replay
from tests.conftest import tactar_command


def _row_observation(replay, policy: RDPPolicy, row: int) -> Observation:
    keys = {*policy.features.proprio, *policy.features.feedback}
    return Observation({k: replay.data[k][row] for k in keys})


def test_both_stages_learn_and_write_their_files(trained: TrainResult) -> None:
    c = trained.curves
    assert len(c["tokenizer_l1"]) == 25 and len(c["diffusion_loss"]) == 25
    assert c["tokenizer_l1"][-1] < 0.5 * c["tokenizer_l1"][0]
    assert c["diffusion_loss"][-1] < 0.7 * c["diffusion_loss"][0]
    run = trained.checkpoint.parent
    summary = json.loads((run / "training.json").read_text())
    assert summary["episodes"] == 3 and summary["val_windows"] > 0
    assert summary["val_position_error_mm"] == pytest.approx(trained.val_position_error_mm)
    assert (run / "training.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a plain tensors-and-strings file: it loads without unpickling code
    blob = torch.load(trained.checkpoint, weights_only=True)
    assert blob["format"] == CHECKPOINT_FORMAT and isinstance(blob["meta"], str)


def test_checkpoint_round_trip_and_foreign_files(trained: TrainResult, tmp_path: Path) -> None:
    model, meta = load_checkpoint(trained.checkpoint.parent)  # the run folder works too
    again, meta2 = load_checkpoint(trained.checkpoint)
    assert meta.features == meta2.features and meta.training["task"] == "wipe"
    for (k, a), (_, b) in zip(model.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert set(meta.pcas) == {"main_gelsight_mini", "main_mctac_5x5"}
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="expected 'tactar-rdp/1'"):
        load_checkpoint(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a tactar policy checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(InputError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_fast_policy_reacts_to_the_newest_tactile_reading(trained: TrainResult,
                                                          wipe_zarr: Path) -> None:
    replay = load_replay(wipe_zarr)
    a, b = RDPPolicy.load(trained.checkpoint, seed=3), RDPPolicy.load(trained.checkpoint, seed=3)
    row = int(np.argmax(np.abs(replay.data["main_gelsight_mini_marker_offset_emb"]).sum(1)))
    for p in (a, b):
        p.observe(_row_observation(replay, p, row))
        p.plan()
    assert a.steps_left == a.horizon
    same = _row_observation(replay, a, row)
    pose_a, width_a = a.act(same)["main"]
    pose_b, width_b = b.act(same)["main"]
    np.testing.assert_array_equal(pose_a, pose_b)  # same seed, same plan, same feedback
    assert width_a == width_b
    # the next step: one policy feels the contact vanish, the other keeps feeling it
    released = Observation(dict(same.values))
    for k in a.features.feedback:
        released.values[k] = np.zeros_like(same.values[k])
    pose_a2, _ = a.act(same)["main"]
    pose_b2, _ = b.act(released)["main"]
    assert np.abs(pose_a2 - pose_b2).max() > 1e-5
    assert a.steps_left == a.horizon - 2


def test_a_crossfade_hands_over_from_the_rest_of_the_old_chunk(trained: TrainResult,
                                                               wipe_zarr: Path) -> None:
    replay = load_replay(wipe_zarr)
    policy = RDPPolicy.load(trained.checkpoint, seed=4)
    obs = _row_observation(replay, policy, 30)
    policy.observe(obs)
    old = policy.sample()
    later = _row_observation(replay, policy, 90)  # another TCP pose: another anchor
    policy.observe(later)
    new = policy.sample()

    def alone(plan, steps: int) -> list[tuple[np.ndarray, float]]:
        p = RDPPolicy.load(trained.checkpoint)
        p.install(plan)
        return [p.act(later)["main"] for _ in range(steps)]

    executed, fade = 5, 6
    old_actions, new_actions = alone(old, executed + fade), alone(new, fade + 1)
    policy.install(old)
    for _ in range(executed):
        policy.act(later)
    policy.install(new, crossfade=fade)
    assert policy.steps_left == policy.horizon  # the new chunk is the one executed
    for k in range(fade):
        pose, width = policy.act(later)["main"]
        (p_old, w_old), (p_new, w_new) = old_actions[executed + k], new_actions[k]
        share = (k + 1) / (fade + 1)
        np.testing.assert_allclose(pose[:3], (1 - share) * p_old[:3] + share * p_new[:3],
                                   atol=1e-6)
        assert width == pytest.approx((1 - share) * w_old + share * w_new, abs=1e-6)
        R = np.stack([pose[3:6], pose[6:9]])
        np.testing.assert_allclose(R @ R.T, np.eye(2), atol=1e-5)  # still a rotation
    # the crossfade is over: the new chunk alone
    np.testing.assert_allclose(policy.act(later)["main"][0], new_actions[fade][0], atol=1e-6)
    # the two chunks do disagree where they overlap (else the test shows nothing)
    assert np.linalg.norm(old_actions[executed][0][:3] - new_actions[0][0][:3]) > 1e-3


def test_a_rebased_chunk_starts_at_the_last_commanded_position(trained: TrainResult,
                                                               wipe_zarr: Path) -> None:
    """``install(rebase=N)``: the new chunk's first executed target is where the last
    commanded one was (the skipped actions were never commanded), the offset fades out
    linearly over N steps, and the chunk then goes on exactly as sampled."""
    replay = load_replay(wipe_zarr)
    policy = RDPPolicy.load(trained.checkpoint, seed=4)
    early, later = _row_observation(replay, policy, 30), _row_observation(replay, policy, 90)
    policy.observe(early)
    old = policy.sample()
    policy.observe(later)
    new = policy.sample()
    skip, steps = 2, 6
    plain = RDPPolicy.load(trained.checkpoint)
    plain.observe(later)
    plain.install(new, skip=skip)
    as_sampled = [plain.act(later)["main"] for _ in range(steps + 2)]
    policy.install(old)
    last = [policy.act(later)["main"][0] for _ in range(5)][-1]
    policy.install(new, skip=skip, rebase=steps)
    offset = last[:3] - as_sampled[0][0][:3]
    assert np.linalg.norm(offset) > 1e-3  # the two chunks disagree (else this shows nothing)
    preview = policy.preview(new)["main"]
    shown = policy.as_installed({"main": preview}, skip)["main"]  # what the page draws
    np.testing.assert_allclose(preview[skip: skip + steps + 2],
                               [a[0][:3] for a in as_sampled], atol=1e-5)
    for k in range(steps + 2):
        pose, width = policy.act(later)["main"]
        share = max(0.0, 1 - k / steps)
        np.testing.assert_allclose(pose[:3], as_sampled[k][0][:3] + share * offset, atol=1e-6)
        np.testing.assert_allclose(shown[skip + k], pose[:3], atol=1e-5)  # drawn as driven
        np.testing.assert_array_equal(pose[3:], as_sampled[k][0][3:])  # rotation untouched
        assert width == as_sampled[k][1]
        if k == 0:
            np.testing.assert_allclose(pose[:3], last[:3], atol=1e-6)
    # after someone else moved the arm, the chunk starts where it was left (continue_from)
    policy.install(old)
    policy.act(later)
    moved = as_sampled[0][0][:3] + np.array([0.02, -0.01, 0.005], np.float32)
    policy.continue_from({"main": moved})
    policy.install(new, skip=skip, rebase=steps)
    np.testing.assert_allclose(policy.act(later)["main"][0][:3], moved, atol=1e-6)
    # the first chunk of an episode has nothing to start from: as sampled
    policy.reset()
    policy.observe(later)
    policy.install(new, skip=skip, rebase=steps)
    np.testing.assert_array_equal(policy.act(later)["main"][0], as_sampled[0][0])
    policy.continue_from(None)  # forgotten: as sampled too
    policy.install(new, skip=skip, rebase=steps)
    np.testing.assert_array_equal(policy.act(later)["main"][0], as_sampled[0][0])


def test_the_runner_rebases_the_chunks_of_a_policy_anchored_at_an_object(
        trained: TrainResult) -> None:
    import dataclasses

    from tactar.sim import open_episode

    tcp = RDPPolicy.load(trained.checkpoint)
    anchored = RDPPolicy.load(trained.checkpoint)
    anchored.meta.window = dataclasses.replace(anchored.meta.window, anchor="vase")
    with open_episode("wipe", tactile=False, cameras=False) as ep:
        def runner(policy: RDPPolicy, **config: int) -> PolicyRunner:
            return PolicyRunner(policy, ep.robot, _NoReadings(),
                                RunnerConfig(execute_steps=12, **config))

        assert runner(tcp).rebase_steps == 0
        assert runner(anchored).rebase_steps == 12  # the executed part of each chunk
        assert runner(anchored, rebase_steps=0).rebase_steps == 0
        assert runner(tcp, rebase_steps=5).rebase_steps == 5
        with pytest.raises(InputError, match="rebase_steps must be >= 0"):
            runner(tcp, rebase_steps=-1)


def test_a_crossfade_longer_than_what_is_left_of_a_chunk_is_refused(
        trained: TrainResult) -> None:
    from tactar.sim import open_episode

    policy = RDPPolicy.load(trained.checkpoint)  # a chunk of 16
    with open_episode("wipe", tactile=False, cameras=False) as ep:
        runner = PolicyRunner(policy, ep.robot, _NoReadings(),
                              RunnerConfig(execute_steps=12, crossfade_steps=4))
        assert runner.crossfade_steps == 4
        with pytest.raises(InputError, match=r"crossfade_steps must be in 0\.\.4"):
            PolicyRunner(policy, ep.robot, _NoReadings(),
                         RunnerConfig(execute_steps=12, crossfade_steps=5))


def test_runner_drives_the_simulated_arm_through_the_robot_interface(
        trained: TrainResult) -> None:
    from tactar.policy._sim_eval import _SimReadings
    from tactar.record._sim import stream_names
    from tactar.sim import open_episode

    policy = RDPPolicy.load(trained.checkpoint)
    with open_episode("wipe", seed=77, tactile_images=False, cameras=False) as ep:
        sensors, _ = stream_names(ep)
        # the interface, not the policy's skill: a policy trained for seconds may press the
        # sponge harder than the demonstrations did (the force stop has its own test below)
        runner = PolicyRunner(policy, ep.robot, _SimReadings(sensors, {}, ep.task),
                              RunnerConfig(execute_steps=8, max_contact_force_n=None))
        start = ep.robot.get_state("main").T_world_tcp.position.copy()
        period = round(1e9 / 24)
        next_ns = ep.robot.time_ns
        for _ in range(round(2.0 / ep.robot.control_dt_s)):
            if ep.robot.time_ns >= next_ns:
                next_ns += period
                runner.step()
            ep.robot.step()
        state = ep.robot.get_state("main")
    assert runner.stats.steps == 48 and runner.stats.plans == 6  # a new chunk every 8 steps
    # a target in the wrong frame would be ~0.3 m off and every one rejected; a policy
    # trained for seconds may start a chunk a few cm from where the last one ended, a jump
    # the safety filter rightly rejects (and holds)
    assert runner.stats.rejected_targets <= 2
    assert state.T_world_target is not None and not state.holding
    # the demonstrations move the sponge down to the surface: so does the policy
    assert np.linalg.norm(state.T_world_tcp.position - start) > 0.005


def test_a_broken_policy_holds_the_arm(trained: TrainResult) -> None:
    from tactar.policy._sim_eval import _SimReadings
    from tactar.record._sim import stream_names
    from tactar.sim import open_episode

    policy = RDPPolicy.load(trained.checkpoint)
    with torch.no_grad():
        policy.model.tokenizer.head.bias.fill_(float("nan"))
    with open_episode("wipe", seed=5, tactile_images=False, cameras=False) as ep:
        sensors, _ = stream_names(ep)
        runner = PolicyRunner(policy, ep.robot, _SimReadings(sensors, {}, ep.task))
        before = ep.robot.get_state("main").T_world_tcp.position.copy()
        with pytest.raises(FloatingPointError):
            runner.step()
        ep.robot.step(0.2)
        state = ep.robot.get_state("main")
    assert state.holding and state.T_world_target is None
    assert np.linalg.norm(state.T_world_tcp.position - before) < 1e-3


def test_contact_force_over_the_limit_stops_the_policy(trained: TrainResult) -> None:
    from tactar.geometry import Transform
    from tactar.policy._sim_eval import _SimReadings
    from tactar.record._sim import stream_names
    from tactar.sim import open_episode

    policy = RDPPolicy.load(trained.checkpoint)
    with open_episode("wipe", seed=5, tactile_images=False, cameras=False) as ep:
        robot = ep.robot
        sensors, _ = stream_names(ep)
        runner = PolicyRunner(policy, robot, _SimReadings(sensors, {}, ep.task),
                              RunnerConfig(max_contact_force_n=10.0))
        runner.step()  # free space: it acts
        assert runner.stopped is None and runner.stats.steps == 1
        # press the fingers into the table, as a bad chunk would
        start = robot.get_state("main").T_world_tcp
        p = start.position.copy()
        for _ in range(40):
            p[2] -= 0.003
            robot.set_tcp_target("main", Transform(p.copy(), start.quat_wxyz))
            robot.step(0.05)
            if np.linalg.norm(robot.get_state("main").wrench_tcp[:3]) > 10.0:
                break
        runner.step()
        assert runner.stopped is not None and "contact force" in runner.stopped
        state = robot.get_state("main")
        assert state.holding and state.T_world_target is None
        runner.step()  # stopped: nothing more is sent
        assert runner.stats.steps == 1 and robot.get_state("main").T_world_target is None


def test_the_force_stop_trips_on_the_control_tick_not_the_next_policy_step(
        trained: TrainResult, tmp_path: Path) -> None:
    """A chunk executed at 24 Hz moves the arm for 42 ms between two policy steps; pressed
    onto the pedestal, the force jumps from 9 N to 77 N in one 8 ms control tick and to 111 N
    in the next. The stop must come on the tick the force passes the limit (as `tactar eval`
    steps the policy), holding the arm there."""
    from tactar.policy import save_checkpoint
    from tactar.policy._sim_eval import _PolicyDriver, _SimReadings
    from tactar.record._sim import stream_names
    from tactar.sim import open_episode
    from tests.conftest import pressing_down

    with open_episode("wipe", seed=1000, tactile_images=False, cameras=False) as ep:
        robot = ep.robot
        R_world_tcp = robot.get_state("main").T_world_tcp.rotation
        save_checkpoint(tmp_path / "policy.pt", *pressing_down(trained.checkpoint, R_world_tcp))
        policy = RDPPolicy.load(tmp_path / "policy.pt")
        sensors, _ = stream_names(ep)
        runner = PolicyRunner(policy, robot, _SimReadings(sensors, {}, ep.task),
                              RunnerConfig(max_contact_force_n=10.0))
        drive = _PolicyDriver(ep, runner)
        ticks_between_steps = round(1.0 / (policy.features.rate_hz * robot.control_dt_s))
        assert ticks_between_steps >= 4  # several control ticks pass between policy steps
        for tick in range(round(2.0 / robot.control_dt_s)):
            force = robot.contact_force_n("main")
            drive(tick)
            if force > 10.0:
                break
            assert runner.stopped is None
            robot.step()
        else:
            pytest.fail("the arm never pressed on the pedestal")
        assert runner.stopped is not None and "contact force" in runner.stopped
        assert robot.get_state("main").T_world_target is None  # holding from this tick on
        steps = runner.stats.steps
        stop_tick = tick
        for later in range(stop_tick + 1, stop_tick + 4 * ticks_between_steps):
            robot.step()
            drive(later)
        assert runner.stats.steps == steps  # stopped: the policy acts no more
        assert robot.get_state("main").T_world_target is None


def test_a_policy_for_one_arm_refuses_a_bimanual_robot(trained: TrainResult) -> None:
    from tactar.sim import open_episode

    policy = RDPPolicy.load(trained.checkpoint)
    with open_episode("lift", tactile=False, cameras=False) as ep, \
            pytest.raises(InputError, match="arm"):
        PolicyRunner(policy, ep.robot, _NoReadings())


class _NoReadings:
    def marker_flow(self, sensor: str) -> None:
        return None

    def camera_rgb(self, camera: str) -> None:
        return None

    def object_pose(self, name: str) -> None:
        return None


def test_train_and_eval_commands(wipe_zarr: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    out = subprocess.run(
        [*tactar_command(), "train", str(wipe_zarr), "--out", str(run), "--tokenizer-epochs", "2",
         "--diffusion-epochs", "2", "--horizon", "16", "--tcp-obs", "relative",
         "--anchor", "vase", "--anchor-within", "0.18", "--json"],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["tokenizer_steps"] > 0 and Path(summary["checkpoint"]).is_file()
    # the observed TCP poses relative to the last one: where the arm is comes from the
    # tracked objects' poses in its TCP frame (the eval below runs it in the simulator)
    window = RDPPolicy.load(run).meta.window
    assert window.relative_obs is True
    # the chunks near the vase in its frame, the grasp's in the TCP's (evaluated below)
    assert window.anchor == "vase" and window.anchor_within == 0.18
    assert "stage 2/2" in out.stderr  # progress bars with rate and ETA go to stderr
    ev = subprocess.run(
        [*tactar_command(), "eval", str(run), "--episodes", "1", "--seconds", "1.5",
         "--max-force", "0",  # no safety stop: a 2-epoch policy may press hard
         "--record", str(tmp_path / "rollouts"), "--json"],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert ev.returncode == 0, ev.stderr
    result = json.loads(ev.stdout.strip().splitlines()[-1])
    assert result["task"] == "wipe" and len(result["episodes"]) == 1
    episode = result["episodes"][0]
    assert 0.0 <= episode["score"] <= 1.0 and episode["steps"] == 36
    assert episode["stopped"] is None
    assert "mean score" in ev.stdout
    # the rollout is an episode file like a demonstration, its commands marked as the policy's
    (recording,) = sorted((tmp_path / "rollouts").glob("*.mcap"))
    assert episode["recording"] == str(recording)
    from mcap.reader import make_reader

    with recording.open("rb") as fh:
        sources = [json.loads(m.data)["source"] for _, _, m in
                   make_reader(fh).iter_messages(topics=["/arm/main/command"])]
    assert len(sources) >= 36 and set(sources) == {"policy"}
    bad = subprocess.run([*tactar_command(), "eval", str(tmp_path / "nothing")],
                         capture_output=True, text=True, timeout=120, check=False)
    assert bad.returncode == 2 and "no such checkpoint" in bad.stderr


def test_one_seed_rolls_out_the_same_whatever_ran_before(trained: TrainResult) -> None:
    from tactar.policy import EvalConfig, evaluate_in_sim

    def rollouts(seed: int, episodes: int) -> list[tuple[float, int]]:
        r = evaluate_in_sim(EvalConfig(
            checkpoint=trained.checkpoint, task="wipe", episodes=episodes, seed=seed,
            seconds=2.0, progress=False, runner=RunnerConfig(max_contact_force_n=None)))
        return [(e.tcp_travel_m, e.plans) for e in r.episodes]

    both = rollouts(1000, 2)
    assert rollouts(1001, 1) == both[1:]  # the diffusion noise is seeded per episode too
    assert both[0] != both[1]


def test_policy_benchmark_reports_its_figures() -> None:
    from tactar.bench.policy import run

    r = run(plans=2, acts=8, train_steps=1).data
    for name in ("tactile", "tactile+camera"):
        f = r[name]
        assert f["plan_ms"]["p50"] > 0 and f["act_ms"]["p50"] > 0
        assert f["train_steps_per_s"]["tokenizer"] > 0 and f["train_steps_per_s"]["diffusion"] > 0
    # the camera's encoder is part of the slow policy only
    assert r["tactile+camera"]["parameters"] > r["tactile"]["parameters"]


def test_impossible_network_shapes_are_config_errors(wipe_zarr: Path, tmp_path: Path) -> None:
    from tactar.errors import ConfigError
    from tactar.policy import ModelConfig, TrainConfig, WindowSpec

    with pytest.raises(ConfigError, match="multiple of the tokenizer's downsample"):
        TrainConfig(dataset=wipe_zarr, out_dir=tmp_path, window=WindowSpec(horizon=30))
    with pytest.raises(ConfigError, match="halve 3 times"):
        TrainConfig(dataset=wipe_zarr, out_dir=tmp_path, window=WindowSpec(horizon=16),
                    model=ModelConfig(down_dims=(8, 16, 32, 64)))


def _tiny(wipe_zarr: Path, out: Path, **model: object) -> RDPPolicy:
    from tactar.policy import ModelConfig, TrainConfig, WindowSpec, train_rdp

    cfg = TrainConfig(dataset=wipe_zarr, out_dir=out, window=WindowSpec(horizon=16),
                      model=ModelConfig(hidden_dim=16, latent_dim=4, down_dims=(16, 32),
                                        **model),  # type: ignore[arg-type]
                      tokenizer_epochs=2, diffusion_epochs=2, progress=False)
    return RDPPolicy.load(train_rdp(cfg).checkpoint)


def _acts_under_two_feedbacks(policy: RDPPolicy, replay, row: int) -> tuple[np.ndarray, ...]:
    outs = []
    for scale in (0.0, 5.0):
        policy.reset()
        obs = _row_observation(replay, policy, row)
        policy.observe(obs)
        torch.manual_seed(0)
        policy.generator.manual_seed(0)
        policy.plan()
        fb = Observation({k: (np.asarray(v) * scale if k in policy.features.feedback else v)
                          for k, v in obs.values.items()})
        outs.append(np.concatenate([np.concatenate([p, [w]])
                                    for p, w in policy.act(fb).values()]))
    return tuple(outs)


def test_diffusion_policy_baseline_samples_actions_and_ignores_feedback(
        wipe_zarr: Path, tmp_path: Path) -> None:
    """--policy dp: no tokenizer; the chunk is sampled in action space and run open loop."""
    policy = _tiny(wipe_zarr, tmp_path / "dp", policy="dp")
    assert policy.model.tokenizer is None
    assert policy.meta.training["policy"] == "dp"
    replay = load_replay(wipe_zarr)
    a, b = _acts_under_two_feedbacks(policy, replay, 40)
    np.testing.assert_allclose(a, b)  # touch does not change what it does
    assert policy.steps_left == policy.horizon - 1


def test_symmetric_tokenizer_ignores_feedback_asymmetric_reads_it(
        wipe_zarr: Path, tmp_path: Path) -> None:
    replay = load_replay(wipe_zarr)
    sym = _tiny(wipe_zarr, tmp_path / "sym", tokenizer="symmetric")
    a, b = _acts_under_two_feedbacks(sym, replay, 40)
    np.testing.assert_allclose(a, b)
    asym = _tiny(wipe_zarr, tmp_path / "asym")
    a, b = _acts_under_two_feedbacks(asym, replay, 40)
    assert np.abs(a - b).max() > 1e-6  # the fast policy reacts to the feedback


def test_the_policy_observes_the_task_objects(wipe_zarr: Path, tmp_path: Path) -> None:
    from tactar.policy._sim_eval import _SimReadings
    from tactar.record._sim import stream_names
    from tactar.sim import open_episode

    policy = _tiny(wipe_zarr, tmp_path / "objects")
    assert policy.features.objects == ("eraser", "vase")
    assert "vase_object_pose" in policy.features.proprio
    with open_episode("wipe", seed=5, tactile_images=False, cameras=False) as ep:
        sensors, _ = stream_names(ep)
        runner = PolicyRunner(policy, ep.robot, _SimReadings(sensors, {}, ep.task))
        obs = runner.observation()
        vase = ep.task.object_poses()["vase"].position
        np.testing.assert_allclose(obs.values["vase_object_pose"][:3], vase, atol=1e-9)
        blind = PolicyRunner(policy, ep.robot, _NoReadings())
        with pytest.raises(InputError, match="tracker does not see it"):
            blind.observation()


def test_bad_training_input_is_one_line_before_any_training(wipe_zarr: Path,
                                                            tmp_path: Path) -> None:
    import shutil

    import zarr

    broken = tmp_path / "nan.zarr"
    shutil.copytree(wipe_zarr, broken)
    pose = zarr.open_group(str(broken), mode="r+")["data/main_robot_tcp_pose"]
    values = pose[:]
    values[30, 0] = np.nan
    pose[:] = values
    for args, expected in (
        (["train", str(broken), "--out", str(tmp_path / "a")], "non-finite observations"),
        (["train", str(wipe_zarr), "--out", str(tmp_path / "b"), "--policy", "ppo"],
         "unknown policy 'ppo'"),
        (["train", str(wipe_zarr), "--out", str(tmp_path / "c"), "--tokenizer", "big"],
         "unknown tokenizer"),
        (["train", str(wipe_zarr), "--out", str(tmp_path / "d"), "--trajectory", "curvy"],
         "unknown trajectory"),
        (["train", str(wipe_zarr), "--out", str(tmp_path / "e"), "--tcp-obs", "sideways"],
         "unknown --tcp-obs 'sideways'"),
        (["train", str(wipe_zarr), "--out", str(tmp_path / "f"), "--anchor-within", "0.2"],
         "anchor_within needs an anchor object"),
    ):
        p = subprocess.run([*tactar_command(), *args], capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 2, p.stderr
        assert expected in p.stderr and "Traceback" not in p.stderr
        assert not (Path(args[args.index("--out") + 1]) / "policy.pt").exists()


def test_init_fine_tunes_the_given_policy(wipe_zarr: Path, trained: TrainResult,
                                          tmp_path: Path) -> None:
    """--init starts from the trained networks, window and normalisers (not random ones),
    and refuses a dataset that lacks what the policy observes."""
    from tactar.errors import ConfigError
    from tactar.policy import TrainConfig, train_rdp

    r = train_rdp(TrainConfig(dataset=wipe_zarr, out_dir=tmp_path / "tuned",
                              init=trained.checkpoint, tokenizer_epochs=0, diffusion_epochs=0,
                              progress=False, val_episodes=0))
    tuned, base = RDPPolicy.load(r.checkpoint), RDPPolicy.load(trained.checkpoint)
    assert tuned.meta.window == base.meta.window and tuned.meta.model == base.meta.model
    for (k, a), (_, b) in zip(tuned.model.tokenizer.state_dict().items(),
                              base.model.tokenizer.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    np.testing.assert_array_equal(tuned.meta.action_norm.scale, base.meta.action_norm.scale)
    # a dataset without the tactile embedding the fast policy reads
    import shutil

    lean = tmp_path / "lean.zarr"
    shutil.copytree(wipe_zarr, lean)
    shutil.rmtree(lean / "data" / base.features.feedback[0])
    with pytest.raises(ConfigError, match="lacks"):
        train_rdp(TrainConfig(dataset=lean, out_dir=tmp_path / "x", init=trained.checkpoint,
                              tokenizer_epochs=0, diffusion_epochs=0, progress=False))
