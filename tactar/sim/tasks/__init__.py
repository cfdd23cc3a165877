"""Simulated tasks of the paper (peel, wipe, bimanual lift), each with an automatic score."""

from __future__ import annotations

from tactar.errors import ConfigError
from tactar.sim.tasks._base import VARIATIONS, SimTask
from tactar.sim.tasks.wipe import WipeTask

TASKS: dict[str, type[SimTask]] = {WipeTask.name: WipeTask}


def make_task(name: str, *, variation: str = "none", seed: int = 0) -> SimTask:
    """A task by name ("wipe", "peel", "lift")."""
    try:
        cls = TASKS[name]
    except KeyError:
        raise ConfigError(f"unknown task {name!r}; use one of {', '.join(TASKS)}") from None
    return cls(variation=variation, seed=seed)


__all__ = ["TASKS", "VARIATIONS", "SimTask", "WipeTask", "make_task"]
