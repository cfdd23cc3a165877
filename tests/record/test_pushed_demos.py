"""DART-style demonstrations (`tactar record --sim --push M`): the arm is pushed off the
expert's path, the recorded commands are the expert's own (what brings it back)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tactar.errors import ConfigError
from tactar.export import ExportConfig, export_zarr
from tactar.record._sim import PushedTargets, SimRecordConfig, record_sim_episodes

pytest.importorskip("mujoco")


def _tcp_vs_command(tmp_path: Path, push_m: float) -> tuple[np.ndarray, np.ndarray]:
    rec = tmp_path / f"rec-{push_m}"
    record_sim_episodes(SimRecordConfig(task="wipe", episodes=1, out_dir=rec, seconds=5.0,
                                        seed=3, cameras=False, tactile_images=False,
                                        push_m=push_m, push_every_s=0.8))
    import zarr

    out = tmp_path / f"data-{push_m}.zarr"
    export_zarr(rec, out, ExportConfig(progress=False))
    data = zarr.open_group(str(out), mode="r")["data"]
    return (np.asarray(data["main_robot_tcp_pose"])[:, :3],
            np.asarray(data["main_target_tcp_pose"])[:, :3])


def test_pushes_move_the_arm_off_the_recorded_commands(tmp_path: Path) -> None:
    tcp0, cmd0 = _tcp_vs_command(tmp_path, 0.0)
    tcp1, cmd1 = _tcp_vs_command(tmp_path, 0.012)
    off0 = np.linalg.norm(tcp0 - cmd0, axis=1)
    off1 = np.linalg.norm(tcp1 - cmd1, axis=1)
    # the pushed arm is off its recorded command by millimetres more than the expert's lag
    p0, p1 = np.percentile(off0, 75), np.percentile(off1, 75)
    assert p1 > p0 + 0.002, (p1, p0)
    # the recorded commands are the expert's smooth path, not the pushes (a ramp of up to
    # 12 mm in 0.15 s would be a 2 mm step at 24 Hz)
    step0 = np.linalg.norm(np.diff(cmd0, axis=0), axis=1).max()
    step1 = np.linalg.norm(np.diff(cmd1, axis=0), axis=1).max()
    assert step1 < step0 + 0.001


def test_push_offsets_are_bounded_ramped_and_come_back_to_zero() -> None:
    class Clock:
        time_s = 0.0

    pushed = PushedTargets(Clock(), max_m=0.01, every_s=0.5, rng=np.random.default_rng(0))
    t = np.arange(0.0, 10.0, 0.008)
    offsets = np.array([pushed.offset("main", float(s)) for s in t])
    size = np.linalg.norm(offsets, axis=1)
    assert size.max() <= 0.01 + 1e-12 and size.max() > 0.003
    assert (size == 0).mean() > 0.2  # between pushes the expert's target goes through as is
    assert np.abs(np.diff(size)).max() < 0.01 * 0.008 / PushedTargets.RAMP_IN_S + 1e-9
    with pytest.raises(ConfigError, match="--push"):
        SimRecordConfig(push_m=0.5)


def test_the_robot_gets_the_pushed_target_the_caller_keeps_its_own() -> None:
    from tactar.sim import open_episode

    with open_episode("wipe", seed=5, tactile=False, tactile_images=False, cameras=False) as ep:
        robot = ep.robot
        pushed = PushedTargets(robot, max_m=0.01, every_s=0.3, rng=np.random.default_rng(1))
        home = robot.get_state("main").T_world_tcp
        seen, pushes = [], []
        for _ in range(400):
            push = pushed.offset("main", robot.time_s)  # what set_tcp_target adds now
            pushes.append(np.linalg.norm(push))
            pushed.set_tcp_target("main", home)
            target = robot.get_state("main").T_world_target
            assert target is not None
            seen.append(np.linalg.norm(target.position - home.position - push))
            robot.step()
            assert pushed.time_s == robot.time_s  # everything else passes through
    assert max(pushes) > 0.003  # it was pushed (400 ticks of 8 ms, a push every 0.3 s)
    assert max(seen) < 1e-9  # exactly the expert's target plus the push of that moment


def test_record_push_from_the_command_line(tmp_path: Path) -> None:
    import subprocess

    from tactar.record import load_episode
    from tests.conftest import tactar_command

    out = tmp_path / "rec"
    args = [*tactar_command(), "record", "--sim", "--task", "wipe", "--seconds", "1",
            "--no-cameras", "--no-tactile-images", "--out", str(out)]
    done = subprocess.run([*args, "--push", "0.01", "--push-in-contact", "across"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (episode,) = sorted(out.glob("*.mcap"))
    meta = load_episode(episode, images=False).metadata
    assert meta["push_m"] == 0.01 and meta["source"] == "sim"
    assert meta["push_in_contact"] == "across"
    for wrong, says in ((["--push", "0.5"], "--push must be within"),
                        (["--push-in-contact", "inward"], "--push-in-contact must be one of")):
        bad = subprocess.run([*args, *wrong], capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2 and says in bad.stderr, bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1
    assert sorted(out.glob("*.mcap")) == [episode]  # nothing recorded


def test_pushed_wipe_demonstrations_have_no_timed_pause_before_the_contact(
        tmp_path: Path) -> None:
    """A wait that a timer ends is invisible to a policy: trained on demonstrations where the
    expert stood still for up to 1.5 s at a waypoint (a push kept the arm off it), wipe
    policies stood there for 5 s and never reached the vase in time."""
    from tactar.record import load_episode

    rec = tmp_path / "rec"
    record_sim_episodes(SimRecordConfig(task="wipe", episodes=2, out_dir=rec, seed=10,
                                        cameras=False, tactile=False, push_m=0.008))
    for path in sorted(rec.glob("*.mcap")):
        arm = load_episode(path, images=False).arms["main"]
        t = (np.asarray(arm.time_ns) - arm.time_ns[0]) / 1e9
        p = np.asarray(arm.position_m)
        width = np.asarray(arm.gripper_width_m)
        touching = np.flatnonzero(-np.asarray(arm.wrench_tcp)[:, 2] > 2.0)
        assert len(touching), "the expert never touched the vase"
        closing = np.flatnonzero(np.abs(np.diff(width[:touching[0]])) > 1e-4)
        grasped = closing[-1] + 1  # the fingers have stopped on the eraser
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
        moving = speed[grasped:touching[0]] > 0.005
        still = longest = 0
        for m in moving:
            still = 0 if m else still + 1
            longest = max(longest, still)
        assert longest * np.median(np.diff(t)) < 0.4, (path.name, longest)
        assert t[touching[0]] < 4.0  # lift, move over, 2.5 cm at 2 cm/s


@pytest.mark.parametrize("mode", ["any", "across", "along"])
def test_pushes_in_contact_go_across_or_along_the_pressing_tool(mode: str) -> None:
    """``--push-in-contact``: while the eraser presses on the vase, the pushes that reach the
    robot have no component along the tool's axis (across), none across it (along), or both."""
    from tactar.sim import open_episode
    from tactar.sim.tasks._base import EXPERT_HZ

    along: list[float] = []
    sideways: list[float] = []

    class Sent:  # what the expert sends vs what reaches the robot, at the moment it is sent
        def __init__(self, inner: PushedTargets) -> None:
            self.inner = inner

        def __getattr__(self, name: str):
            return getattr(self.inner, name)

        def set_tcp_target(self, arm: str, T):
            accepted = self.inner.set_tcp_target(arm, T)
            state = self.inner.robot.get_state(arm)
            if np.linalg.norm(state.wrench_tcp[:3]) > PushedTargets.CONTACT_N:
                push = state.T_world_target.position - T.position
                axis = state.T_world_tcp.rotation[:, 2]
                along.append(abs(float(push @ axis)))
                sideways.append(float(np.linalg.norm(push - (push @ axis) * axis)))
            return accepted

    with open_episode("wipe", seed=4, tactile=False, tactile_images=False, cameras=False) as ep:
        pushed = PushedTargets(ep.robot, max_m=0.01, every_s=0.4, rng=np.random.default_rng(2),
                               in_contact=mode)
        expert = ep.task.expert(Sent(pushed))
        every = max(1, round(1.0 / (EXPERT_HZ * ep.robot.control_dt_s)))
        for tick in range(round(6.5 / ep.robot.control_dt_s)):
            if tick % every == 0:
                next(expert, None)
            ep.robot.step()
    assert len(along) > 50, "the eraser hardly touched the vase"
    if mode != "along":
        assert max(sideways) > 0.002  # pushed across while in contact
    if mode != "across":
        assert max(along) > 0.002  # pushed into or off the surface while in contact
    if mode == "across":
        assert max(along) < 1e-9
    if mode == "along":  # the axis turns with the tool within a tick: a trace of it
        assert max(sideways) < 1e-3


def test_an_unknown_push_in_contact_mode_is_refused() -> None:
    with pytest.raises(ConfigError, match="in_contact must be one of"):
        PushedTargets(object(), max_m=0.01, every_s=0.4, rng=np.random.default_rng(0),
                      in_contact="sideways")


def _arm_and_commands(rec: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          np.ndarray]:
    """(time s, TCP position, TCP z axis, pressing force) of the arm and the commanded
    positions at the arm's times, of the one episode in ``rec``."""
    from tactar.geometry import quat_to_matrix
    from tactar.record import load_episode

    (path,) = sorted(rec.glob("*.mcap"))
    ep = load_episode(path, images=False)
    arm, cmd = ep.arms["main"], ep.commands["main"]
    t = np.asarray(arm.time_ns, dtype=np.int64)
    keep = ~np.isnan(np.asarray(cmd.position_m)[:, 0])
    ct, cp = np.asarray(cmd.time_ns)[keep], np.asarray(cmd.position_m)[keep]
    last = np.clip(np.searchsorted(ct, t, side="right") - 1, 0, len(ct) - 1)
    axis = np.array([quat_to_matrix(q)[:, 2] for q in np.asarray(arm.quat_wxyz)])
    return ((t - t[0]) / 1e9, np.asarray(arm.position_m), axis,
            -np.asarray(arm.wrench_tcp)[:, 2], cp[last])


def test_a_lift_takes_the_pressing_tool_well_clear_and_the_expert_comes_back_down(
        tmp_path: Path) -> None:
    """``--push-lift M``: once per episode, soon after the eraser first presses on the vase,
    the arm is lifted off along the tool by 0.5-1 x M; the recorded commands stay the
    expert's, on the surface (a policy that lost it learns to go back down), and the pushes
    are those of the episode without the lift."""
    def record(lift_m: float) -> Path:
        rec = tmp_path / f"rec-{lift_m}"
        record_sim_episodes(SimRecordConfig(
            task="wipe", episodes=1, out_dir=rec, seed=6, seconds=6.5, cameras=False,
            tactile_images=False, push_m=0.008, push_in_contact="along", push_lift_m=lift_m))
        return rec

    runs = {lift: _arm_and_commands(record(lift)) for lift in (0.0, 0.06)}
    behind = {}  # how far the TCP is behind its command along the tool (off the surface: > 0)
    for lift, (_t, tcp, axis, _force, cmd) in runs.items():
        behind[lift] = np.einsum("ij,ij->i", cmd - tcp, axis)
    t0, tcp0, _, force0, _ = runs[0.0]
    t1, tcp1, _, force1, _ = runs[0.06]
    assert len(t0) == len(t1) and t1[-1] > 6.0
    first = int(np.flatnonzero(force0 > PushedTargets.CONTACT_N)[0])
    # up to the first contact the two episodes are the same (the same pushes)
    assert np.abs(tcp1[:first] - tcp0[:first]).max() < 1e-6
    # lifted 30-60 mm off while the expert's command stays at the surface it pressed on;
    # without the lift the arm stays within a push (8 mm) and the pad's give of its command
    assert behind[0.06][first:].max() > 0.03, behind[0.06].max()
    assert behind[0.0][first:].max() < 0.02, behind[0.0].max()
    # and it came back down: pressing again after the lift
    lifted = np.flatnonzero(behind[0.06] > 0.03)
    assert (force1[lifted[-1]:] > 2.0).any()


def test_push_lift_from_the_command_line_and_its_errors(tmp_path: Path) -> None:
    import subprocess

    from tactar.record import load_episode
    from tests.conftest import tactar_command

    out = tmp_path / "rec"
    args = [*tactar_command(), "record", "--sim", "--task", "wipe", "--seconds", "1",
            "--no-cameras", "--no-tactile-images", "--out", str(out), "--push", "0.008"]
    done = subprocess.run([*args, "--push-in-contact", "along", "--push-lift", "0.05"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (episode,) = sorted(out.glob("*.mcap"))
    assert load_episode(episode, images=False).metadata["push_lift_m"] == 0.05
    for wrong, says in ((["--push-in-contact", "across", "--push-lift", "0.05"],
                         "--push-lift lifts the arm off"),
                        (["--push-in-contact", "along", "--push-lift", "0.2"],
                         "--push-lift must be within")):
        bad = subprocess.run([*args, *wrong], capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2 and says in bad.stderr, bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1
    assert sorted(out.glob("*.mcap")) == [episode]
