"""Simulated tasks of the paper (peel, wipe, bimanual lift), each with an automatic score."""

from __future__ import annotations

from typing import Any

from tactar.errors import ConfigError
from tactar.sim.tasks._base import EXPERT_HZ, VARIATIONS, SimTask, stratified_placements
from tactar.sim.tasks.lift import LiftTask
from tactar.sim.tasks.peel import PeelTask
from tactar.sim.tasks.wipe import WipeTask

TASKS: dict[str, type[SimTask]] = {t.name: t for t in (LiftTask, PeelTask, WipeTask)}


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
    "TASKS",
    "VARIATIONS",
    "LiftTask",
    "PeelTask",
    "SimTask",
    "WipeTask",
    "make_task",
    "stratified_placements",
]
