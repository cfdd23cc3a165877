"""Choosing the slow policy's weights by rollouts in the simulator.

A diffusion loss says little about whether a policy does its task: two trainings of one
protocol with the same held-out error can score 0.95 and 0.00 on wipe. diffusion_policy keeps
its checkpoints by their rollout score; this does the same inside ``tactar train``: every few
epochs of stage 2 the averaged (EMA) weights run a handful of episodes of the dataset's task,
and the training ends with the weights that scored best. The episodes use their own seeds
(500 ...), neither the demonstrations' (0 ...) nor ``tactar eval``'s (1000 ...), so the
figures ``tactar eval`` reports stay on scenes nothing was chosen on.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tactar.errors import ConfigError


@dataclass(frozen=True)
class RolloutSelection:
    """Rollout checks of stage 2 (``tactar train --select-rollouts N``).

    Attributes:
        episodes: episodes per check; 0: no checks, the last weights are kept.
        every_epochs: a check after every this many stage-2 epochs, and one at the end.
        seed: the first check episode's seed (episode k: ``seed + k``, the same at every
            check, so the checks differ by the weights only).
        variation: the perturbation of the check episodes ("none", "before-contact",
            "after-contact").
        task: the simulated task; None: the one the dataset was recorded on.
    """

    episodes: int = 0
    every_epochs: int = 25
    seed: int = 500
    variation: str = "none"
    task: str | None = None

    def __post_init__(self) -> None:
        if self.episodes < 0:
            raise ConfigError(f"--select-rollouts must be >= 0, got {self.episodes}")
        if self.every_epochs < 1:
            raise ConfigError(f"--select-every must be >= 1 epoch, got {self.every_epochs}")
        if not self.enabled:
            return
        from tactar.sim.tasks import VARIATIONS  # MuJoCo: only when checks will run

        if self.variation not in VARIATIONS:
            raise ConfigError(f"unknown --select-variation {self.variation!r}; use "
                              f"{', '.join(VARIATIONS)}")

    @property
    def enabled(self) -> bool:
        return self.episodes > 0

    def resolved_task(self, dataset_task: str | None) -> str:
        """The task the checks run, or a clear error before any training."""
        from tactar.sim.tasks import TASKS

        task = self.task or dataset_task
        if task is None:
            raise ConfigError("--select-rollouts: the dataset does not say its task; pass "
                              f"--select-task ({', '.join(TASKS)})")
        if task not in TASKS:
            raise ConfigError(f"--select-rollouts: {task!r} is not a simulated task "
                              f"({', '.join(TASKS)}); pass --select-task or train without "
                              "rollout checks")
        return task

    def due(self, epoch: int, total: int) -> bool:
        """Whether the weights after stage-2 epoch ``epoch`` (1-based) are checked."""
        return self.enabled and (epoch % self.every_epochs == 0 or epoch == total)


def choose_checked(checks: list[dict[str, Any]]) -> int:
    """The index of the best-scoring check, the later one on a tie (more trained, and the
    last weights when nothing scores better)."""
    if not checks:
        raise ValueError("no rollout checks to choose from")
    return max(range(len(checks)), key=lambda i: (checks[i]["mean_score"], i))


def run_check(model: Any, meta: Any, ema: dict[str, Any], selection: RolloutSelection,
              task: str, path: Path, device: str) -> dict[str, Any]:
    """Score the EMA weights ``ema`` of ``model``: written to ``path`` as a checkpoint, run by
    :func:`tactar.policy.evaluate_in_sim` exactly as ``tactar eval`` would, then removed."""
    from tactar.policy._policy import save_checkpoint
    from tactar.policy._sim_eval import EvalConfig, evaluate_in_sim

    snapshot = copy.deepcopy(model)
    snapshot.diffusion.load_state_dict(ema["diffusion"])
    snapshot.cameras.load_state_dict(ema["cameras"])
    snapshot.eval()
    save_checkpoint(path, snapshot, meta)
    try:
        r = evaluate_in_sim(EvalConfig(
            checkpoint=path, task=task, episodes=selection.episodes, seed=selection.seed,
            variation=selection.variation, device=device, progress=False))
    finally:
        path.unlink(missing_ok=True)
    return {"mean_score": round(r.mean_score, 4),
            "scores": [round(e.score, 4) for e in r.episodes],
            "travel_m": [e.tcp_travel_m for e in r.episodes],
            "max_force_n": round(max(e.max_contact_force_n for e in r.episodes), 2),
            "stopped": sum(e.stopped is not None for e in r.episodes)}

