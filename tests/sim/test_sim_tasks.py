"""Tasks: scripted experts score like the paper's demonstrations, perturbations happen,
everything is seeded, and the arms holding still score 0."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tactar.errors import ConfigError
from tactar.geometry import Transform
from tactar.sim import SimRunConfig, run_sim
from tactar.sim.tasks import TASKS, make_task, stratified_placements

FAST = {"cameras": False, "tactile": False}


@pytest.mark.parametrize("task", ["wipe", "peel", "lift"])
def test_scripted_expert_scores_at_least_0_8_without_perturbation(task: str) -> None:
    r = run_sim(SimRunConfig(task=task, scripted=True, seed=1, **FAST))
    assert r.score >= 0.8, r.task_info
    assert r.first_contact_s is not None and r.perturbed_at_s is None
    assert r.unstable_steps == 0
    assert 0.5 < r.max_tool_contact_force_n < 40.0


@pytest.mark.parametrize(
    ("task", "variation"), [("wipe", "after-contact"), ("peel", "before-contact")]
)
def test_perturbations_move_the_object_and_the_expert_recovers(task: str, variation: str) -> None:
    r = run_sim(SimRunConfig(task=task, variation=variation, scripted=True, seed=2, **FAST))
    assert r.perturbed_at_s is not None
    if variation == "after-contact":
        assert r.perturbed_at_s > r.first_contact_s
        # the wipe expert follows the moved vase through the force, not by its pose jumping
        # 15-25 mm with it (which plunged the eraser at 35 N on this seed): inside the band
        assert r.max_tool_contact_force_n < 20.0
    else:
        assert r.first_contact_s is None or r.perturbed_at_s < r.first_contact_s
    assert r.score >= 0.5


@pytest.mark.parametrize("task", ["wipe", "peel", "lift"])
def test_holding_still_scores_zero(task: str) -> None:
    r = run_sim(SimRunConfig(task=task, scripted=False, seconds=1.0, **FAST))
    assert r.score == 0.0
    assert r.first_contact_s is None


def test_runs_are_reproducible_from_the_seed() -> None:
    cfg = SimRunConfig(
        task="peel", variation="after-contact", scripted=True, seed=5, seconds=8.0, **FAST
    )
    a, b = run_sim(cfg).to_dict(), run_sim(cfg).to_dict()
    for d in (a, b):
        d.pop("wall_seconds")
        d.pop("real_time_factor")
        d.pop("cpu_real_time_factor")
    assert a == b
    c = run_sim(SimRunConfig(**{**cfg.__dict__, "seed": 6})).to_dict()
    assert c["perturbed_at_s"] != a["perturbed_at_s"]


def test_bad_task_options_say_what_is_allowed() -> None:
    with pytest.raises(ConfigError, match="lift, peel, wipe"):
        make_task("cut")
    with pytest.raises(ConfigError, match="before-contact"):
        make_task("wipe", variation="sometimes")
    with pytest.raises(ConfigError, match="soft or hard"):
        make_task("lift", cup="glass")


def test_stratified_placements_put_one_in_every_stratum_of_every_range() -> None:
    u = stratified_placements(20, 4, seed=3)
    assert u.shape == (20, 4) and np.all((u >= 0) & (u < 1))
    for column in u.T:  # a Latin hypercube: each twentieth of each range holds one
        assert sorted(np.floor(column * 20).astype(int).tolist()) == list(range(20))
    np.testing.assert_array_equal(u, stratified_placements(20, 4, seed=3))
    assert not np.array_equal(u, stratified_placements(20, 4, seed=4))
    with pytest.raises(ConfigError, match="n >= 1"):
        stratified_placements(0, 4)


@pytest.mark.parametrize(("task", "body"), [("wipe", "vase"), ("peel", "cucumber"),
                                            ("lift", "cup")])
def test_a_given_placement_places_the_object_and_keeps_the_seeds_perturbation(
        task: str, body: str) -> None:
    from tactar.sim import open_episode

    ranges = np.array(TASKS[task].placement_ranges)
    corner = np.arange(len(ranges)) % 2  # low, high, low, high
    seeded = make_task(task, seed=7, variation="after-contact")
    with open_episode(task, variation="after-contact", seed=7, placement=corner.tolist(),
                      tactile=False, cameras=False) as ep:
        placed = ep.task
        expected = np.where(corner == 1, ranges[:, 1], ranges[:, 0])
        np.testing.assert_allclose(placed.placement, expected)
        assert not np.allclose(seeded.placement, expected)
        # where the scene put the object: the seed's placement moved by the difference
        T_seeded = _started_at(task, body, seeded)
        ep.robot.step()  # one control tick: the scene's poses computed
        T = ep.task.object_poses()[body]
        shift = (expected - seeded.placement)[:3]
        np.testing.assert_allclose(T.position[:len(shift)] - T_seeded.position[:len(shift)],
                                   shift, atol=1e-6)
        if len(ranges) == 4:  # the yaw
            yaw = 2 * np.arctan2(T.quat_wxyz[3], T.quat_wxyz[0])
            assert abs(yaw - expected[3]) < 1e-6
        # the draws after the placement (the perturbation's) are the seed's
        assert placed.rng.random() == seeded.rng.random()
    for wrong in ([0.5], [0.5, 0.5, 0.5, 1.5] if len(ranges) == 4 else [0.5, -0.1]):
        with pytest.raises(ConfigError, match="unit coordinates in"):
            make_task(task, placement=wrong)


def _started_at(task: str, body: str, seeded: Any) -> Transform:
    from tactar.sim import open_episode

    with open_episode(task, variation=seeded.variation, seed=seeded.seed, tactile=False,
                      cameras=False) as ep:
        np.testing.assert_array_equal(ep.task.placement, seeded.placement)
        ep.robot.step()
        return ep.task.object_poses()[body]


def test_the_wipe_sponge_gives_and_the_arm_feels_its_force() -> None:
    """The eraser's pad is a spring: the expert presses it ~1 cm in for a mid-band force
    (so a policy a few mm off stays in the band), and the force reaches the TCP wrench
    through the pad, which is payload too."""
    from tactar.sim import open_episode
    from tactar.sim.tasks._base import EXPERT_HZ, contact_normal_force
    from tactar.sim.tasks.wipe import FORCE_BAND_N

    with open_episode("wipe", seed=3, tactile=False, cameras=False) as ep:
        robot, task = ep.robot, ep.task
        expert = task.expert(robot)
        every = max(1, round(1.0 / (EXPERT_HZ * robot.control_dt_s)))
        pad = robot.model.joint("eraser_pad")
        pressed: list[tuple[float, float, float]] = []
        for k in range(round(task.default_seconds / robot.control_dt_s)):
            if k % every == 0:
                next(expert, None)
            robot.step()
            force, _ = contact_normal_force(robot, task._eraser, task._vase)
            if FORCE_BAND_N[0] <= force <= FORCE_BAND_N[1]:
                pressed.append((force, -robot.get_state("main").wrench_tcp[2],
                                -robot.data.qpos[pad.qposadr[0]]))
        assert task.score() == 1.0
    force, felt, compression = np.asarray(pressed).T
    assert len(pressed) > 100  # the sweep, ~2 s of ticks
    assert np.median(compression) > 0.008  # ~1 cm of give at the regulated force
    assert np.median(np.abs(felt - force) / force) < 0.25  # the arm feels the pad's force


def test_the_lift_pads_give_and_each_arm_feels_its_clamp() -> None:
    """Each handle's foam pad is a spring: at the expert's clamp force the pads are pressed
    millimetres in (a few mm of error stay under the squeeze limit) and each arm's TCP
    wrench carries its pad's clamp force."""
    from tactar.sim import open_episode
    from tactar.sim.tasks._base import EXPERT_HZ

    with open_episode("lift", seed=3, tactile=False, cameras=False) as ep:
        robot, task = ep.robot, ep.task
        expert = task.expert(robot)
        every = max(1, round(1.0 / (EXPERT_HZ * robot.control_dt_s)))
        pads = {a: robot.model.joint(f"pad_{a}").qposadr[0] for a in ("left", "right")}
        clamped: list[tuple[float, float, float]] = []
        for k in range(round(task.default_seconds / robot.control_dt_s)):
            if k % every == 0:
                next(expert, None)
            robot.step()
            forces = task.clamp_forces(robot)
            for arm, force in forces.items():
                if force > 0.5:
                    st = robot.get_state(arm)
                    felt = abs((st.T_world_tcp.rotation @ st.wrench_tcp[:3])[1])
                    clamped.append((force, felt, -robot.data.qpos[pads[arm]]))
        assert task.score() == 1.0
    force, felt, compression = np.asarray(clamped).T
    assert len(clamped) > 1000  # both arms through the lift and the hold
    assert np.median(compression) > 0.003
    assert np.median(np.abs(felt - force) / force) < 0.25


class _TargetLog:
    """The robot the expert drives (DART-pushed as `tactar record --push` does), keeping each
    arm's target as the expert sent it."""

    def __init__(self, robot: Any, seed: int) -> None:
        from tactar.record._sim import PushedTargets, SimRecordConfig

        self.robot = robot
        self.pushed = PushedTargets(robot, max_m=0.008, every_s=SimRecordConfig.push_every_s,
                                    rng=np.random.default_rng([seed, 1]))
        self.sent: dict[str, np.ndarray] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self.robot, name)

    def set_tcp_target(self, arm: str, T_world_target: Transform) -> Transform | None:
        self.sent[arm] = np.asarray(T_world_target.position).copy()
        return self.pushed.set_tcp_target(arm, T_world_target)


@pytest.mark.parametrize(("task", "seed"), [("peel", 6), ("peel", 11), ("peel", 13),
                                            ("wipe", 6), ("lift", 6)])
def test_the_expert_never_stands_still_between_moves(task: str, seed: int) -> None:
    """A demonstration that stands still for a time nothing shows (a waypoint's settle timing
    out while a push holds the arm 3-4 mm off it) teaches a policy to stand there: peel
    policies trained on 3 such demonstrations of 20 hovered over the cucumber for the whole
    episode on 2 of 10 seeds. From its first move to its last the expert's target moves."""
    from tactar.record._sim import _ExpertDriver
    from tactar.sim import open_episode
    from tactar.sim.tasks._base import EXPERT_HZ

    with open_episode(task, seed=seed, tactile=False, cameras=False) as ep:
        log = _TargetLog(ep.robot, seed)
        every = max(1, round(1.0 / (EXPERT_HZ * ep.robot.control_dt_s)))
        drive = _ExpertDriver(ep.task.expert(log), every)  # as `tactar record` steps it
        targets: list[np.ndarray] = []
        for k in range(round(ep.task.default_seconds / ep.robot.control_dt_s)):
            drive(k)
            if drive.expert is None:
                break
            if k % every == 0:
                targets.append(np.concatenate([log.sent[a] for a in sorted(log.sent)])
                               if log.sent else np.zeros(3 * len(ep.robot.arm_names)))
            ep.robot.step()
    steps = np.linalg.norm(np.diff(np.asarray(targets), axis=0), axis=1)
    moving = np.flatnonzero(steps > 1e-5)
    assert len(moving) > 100  # the expert moved (grasp -> approach -> contact)
    first, last = int(moving[0]), int(moving[-1])
    still = longest = 0
    for s in steps[first:last + 1]:
        still = still + 1 if s <= 1e-5 else 0
        longest = max(longest, still)
    assert longest / EXPERT_HZ < 0.6, f"the target stood still {longest / EXPERT_HZ:.2f} s"


@pytest.mark.parametrize(("seed", "least"), [(12, 1.0), (13, 0.5), (2, 1.0)])
def test_the_wipe_expert_follows_a_vase_moved_past_its_pads_travel(seed: int,
                                                                   least: float) -> None:
    """After contact the vase moves 15-25 mm away (and up to 10 mm aside); the expert follows
    it through the force from the surface it touched. With its standoff bounded by the pad's
    30 mm travel it stopped short at 0.9-1.0 N (under the band's 2 N, where it searches but
    does not wipe) and scored 0 on seeds 12 and 13 (13 now loses 2 marks of 30 to the vase's
    sideways move: 0.5); on seed 2 the vase stays within reach, and is followed as before."""
    r = run_sim(SimRunConfig(task="wipe", variation="after-contact", scripted=True, seed=seed,
                             **FAST))
    assert r.perturbed_at_s is not None and r.perturbed_at_s > r.first_contact_s
    assert r.score >= least, r.task_info
    assert r.max_tool_contact_force_n < 20.0
