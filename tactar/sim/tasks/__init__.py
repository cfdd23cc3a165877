"""Simulated tasks of the paper (peel, wipe, bimanual lift), each with an automatic score."""

from __future__ import annotations

from typing import Any

from tactar.errors import ConfigError
from tactar.sim.tasks._base import EXPERT_HZ, VARIATIONS, SimTask, stratified_placements
from tactar.sim.tasks.lift import LiftTask
from tactar.sim.tasks.peel import PeelTask
from tactar.sim.tasks.wipe import WipeTask

TASKS: dict[str, type[SimTask]] = {t.name: t for t in (LiftTask, PeelTask, WipeTask)}


PLACEMENTS = ("random", "stratified")
"""How a set of episodes places its objects (``tactar record --placement``)."""


def placement_design(task: str, episodes: int, how: str, seed: int = 0,
                     ) -> tuple[tuple[float, ...], ...] | None:
    """The start placement of each of ``episodes`` episodes of ``task`` (one row of unit
    coordinates per episode, ``SimTask(placement=row)``): None for "random" (each drawn from
    its own seed), a Latin hypercube seeded by ``seed`` for "stratified"."""
    if how not in PLACEMENTS:
        raise ConfigError(f"--placement must be random or stratified, got {how!r}")
    if how == "random":
        return None
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; use one of {', '.join(TASKS)}")
    design = stratified_placements(episodes, len(TASKS[task].placement_ranges), seed)
    return tuple(tuple(float(v) for v in row) for row in design)


def make_task(name: str, *, variation: str = "none", seed: int = 0, **options: Any) -> SimTask:
    """A task by name ("wipe", "peel", "lift"); ``options`` go to its constructor
    (``cup="hard"`` for lift)."""
    try:
        cls = TASKS[name]
    except KeyError:
        raise ConfigError(f"unknown task {name!r}; use one of {', '.join(TASKS)}") from None
    return cls(variation=variation, seed=seed, **options)


__all__ = [
    "EXPERT_HZ",
    "PLACEMENTS",
    "TASKS",
    "VARIATIONS",
    "LiftTask",
    "PeelTask",
    "SimTask",
    "WipeTask",
    "make_task",
    "placement_design",
    "stratified_placements",
]
