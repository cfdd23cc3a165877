"""Display re-zero when the gripper is stably closed (paper appendix, TactAR details).

Under a firm grasp the outward dilation dominates the arrows; re-zeroing the *display*
when the grasp becomes stable makes shear and twist readable again. Recorded flow stays
raw. Thresholds follow the paper's code: closed = force >= 15 N and width range < 1 mm
over 30 samples; open = force < 5 N.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from tactar.tactile._profile import SensorProfile
from tactar.tactile._types import ArrowField, MarkerFrame
from tactar.tactile.field import MarkerArrows

GraspState = Literal["open", "closed", "moving"]


@dataclass(frozen=True)
class GraspStabilityConfig:
    closed_force_n: float = 15.0
    open_force_n: float = 5.0
    width_range_m: float = 0.001
    window: int = 30


class GraspStability:
    """Classifies gripper samples into open / stable-closed / moving."""

    def __init__(self, config: GraspStabilityConfig | None = None) -> None:
        self.config = config or GraspStabilityConfig()
        self._widths: deque[float] = deque(maxlen=self.config.window)
        self._forces: deque[float] = deque(maxlen=self.config.window)
        self.state: GraspState = "open"

    def update(self, width_m: float, force_n: float) -> GraspState:
        self._widths.append(float(width_m))
        self._forces.append(float(force_n))
        cfg = self.config
        if force_n < cfg.open_force_n:
            self.state = "open"
        elif (
            len(self._widths) == cfg.window
            and min(self._forces) >= cfg.closed_force_n
            and max(self._widths) - min(self._widths) < cfg.width_range_m
        ):
            self.state = "closed"
        elif self.state != "closed":
            self.state = "moving"
        return self.state


class DisplayBaseline:
    """Holds the flow captured when the grasp became stable; cleared when it opens."""

    def __init__(self, config: GraspStabilityConfig | None = None) -> None:
        self.stability = GraspStability(config)
        self.baseline_px: NDArray[np.float64] | None = None
        self._latest_flow: NDArray[np.float64] | None = None

    def observe_flow(self, flow_px: NDArray[np.float64]) -> None:
        self._latest_flow = flow_px

    def observe_gripper(self, width_m: float, force_n: float) -> None:
        before = self.stability.state
        state = self.stability.update(width_m, force_n)
        if state == "closed" and before != "closed" and self._latest_flow is not None:
            self.baseline_px = self._latest_flow.copy()
        elif state == "open":
            self.baseline_px = None

    def display_flow(self, flow_px: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.baseline_px is None or self.baseline_px.shape != flow_px.shape:
            return flow_px
        return flow_px - self.baseline_px


class DisplayArrows:
    """Display arrows of one optical sensor: raw flow minus the stable-grasp baseline.

    Thread-safe: frames arrive on the tracking thread, gripper samples on another.
    """

    def __init__(self, profile: SensorProfile, config: GraspStabilityConfig | None = None) -> None:
        self._baseline = DisplayBaseline(config)
        self._arrows = MarkerArrows(profile)
        self._lock = threading.Lock()

    def __call__(self, frame: MarkerFrame) -> ArrowField:
        with self._lock:
            self._baseline.observe_flow(frame.flow_px)
            baseline = self._baseline.baseline_px
        return self._arrows(frame, baseline_px=baseline)

    def observe_gripper(self, width_m: float, force_n: float) -> None:
        with self._lock:
            self._baseline.observe_gripper(width_m, force_n)
