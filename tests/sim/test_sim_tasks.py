"""Tasks: scripted experts score like the paper's demonstrations, perturbations happen,
everything is seeded, and the arms holding still score 0."""

from __future__ import annotations

import pytest

from tactar.errors import ConfigError
from tactar.sim import SimRunConfig, run_sim
from tactar.sim.tasks import make_task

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
