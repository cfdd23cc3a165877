"""Helpers shared by benchmarks: one-core pinning, a machine-speed reference, a figure table."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np


def pin_one_core() -> str:
    """Run this process (and OpenCV) on a single core, as the targets are stated."""
    import cv2

    cv2.setNumThreads(1)
    try:
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"core {core}"
    except (AttributeError, OSError):
        return "unpinned"


def machine_reference_us() -> float:
    """Best-of-7 time of one OpenCV colour conversion of a working image, in microseconds."""
    import cv2

    image = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    best = np.inf
    for _ in range(7):
        start = time.perf_counter_ns()
        for _ in range(200):
            cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        best = min(best, (time.perf_counter_ns() - start) / 200 / 1e3)
    return float(best)


def percentiles_ms(samples_ns: list[int] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(samples_ns, dtype=np.float64) / 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


@dataclass(frozen=True)
class Figure:
    """One measured figure against its target (lower is better unless ``higher``; with
    ``within``, the value must equal the target to that tolerance)."""

    name: str
    value: float
    target: float
    unit: str
    higher: bool = False
    within: float | None = None

    @property
    def ok(self) -> bool:
        if self.within is not None:
            return abs(self.value - self.target) <= self.within
        return self.value >= self.target if self.higher else self.value <= self.target

    @property
    def ratio(self) -> float:
        """value / target (<= 1 meets a ceiling; >= 1 meets a floor)."""
        return self.value / self.target if self.target else float("inf")

    def line(self) -> str:
        if self.within is not None:
            target = f"== {self.target:g} +/- {self.within:g}"
        else:
            target = f"{'>=' if self.higher else '<='} {self.target:g}"
        mark = "ok  " if self.ok else "MISS"
        ratio = f", ratio {self.ratio:.2f}" if self.target else ""
        return (
            f"{mark} {self.name:52s} {self.value:10.3f} {self.unit:6s} "
            f"(target {target} {self.unit}{ratio})"
        )


def process_cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far (Linux ``/proc``; NaN elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")
