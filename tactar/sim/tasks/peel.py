"""Peeling: grasp a peeler, stroke its blade along a cucumber held mid-air.

The cucumber is a capsule (axis along its body x) held by a mocap "hand"; the peeler is
a handle with a transverse blade. The cucumber's cylindrical part is split into
``N_BINS`` bins along its axis; a bin is peeled when a blade-cucumber contact point lies
in it while the blade's normal force is inside ``FORCE_BAND_N``. Score: peeled fraction
normalised by the demonstrations' average fraction (``DEMO_FRACTION``), clipped to 1.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar

import numpy as np

from tactar.geometry import Transform
from tactar.sim._robot import SimRobot
from tactar.sim._scene import SceneSpec
from tactar.sim.tasks._base import (
    R_DOWN,
    Commander,
    Holder,
    HolderMove,
    SimTask,
    ToolClip,
    body_geoms,
    clip_xml,
    contact_normal_force,
    free_tool_xml,
    pose,
    random_offset,
)

TOOL_START = np.array([0.42, -0.22, 0.14])
TOOL_LENGTH_M = 0.071  # TCP -> lowest point of the blade along TCP z
CUCUMBER_POS = np.array([0.52, 0.0, 0.17])
CUCUMBER_RADIUS_M = 0.022
CUCUMBER_HALF_M = 0.09  # half length of the cylindrical part
N_BINS = 36
FORCE_BAND_N = (1.5, 12.0)
TARGET_FORCE_N = 4.0
DEMO_FRACTION = 0.9
GRASP_FORCE_N = 25.0
STROKE_SPEED_M_S = 0.04
FORCE_GAIN_M_PER_NS = 0.002


class PeelTask(SimTask):
    name: ClassVar[str] = "peel"
    objects: ClassVar[tuple[str, ...]] = ("peeler", "cucumber")
    default_seconds: ClassVar[float] = 12.0
    placement_ranges: ClassVar[tuple[tuple[float, float], ...]] = (
        (-0.015, 0.015), (-0.015, 0.015), (-0.015, 0.015), (-0.15, 0.15))
    """The cucumber's offset from ``CUCUMBER_POS`` (x, y, z; m) and its yaw (rad)."""

    def __init__(self, *, variation: str = "none", seed: int = 0,
                 placement: Sequence[float] | None = None) -> None:
        super().__init__(variation=variation, seed=seed, placement=placement)
        self.peeled = np.zeros(N_BINS, dtype=bool)
        self.cucumber_pos = CUCUMBER_POS + self.placement[:3]
        self.cucumber_yaw = float(self.placement[3])

    def scene(self) -> SceneSpec:
        peeler = (
            '<geom name="peeler_handle" class="object" type="box" size="0.012 0.01 0.04" '
            'pos="0 0 0.015" rgba="0.2 0.5 0.25 1"/>'
            '<geom class="object" type="box" size="0.004 0.004 0.006" pos="0 0 0.061" '
            'rgba="0.6 0.6 0.6 1"/>'
            '<geom name="blade" class="object" type="capsule" size="0.003" '
            'fromto="0 -0.018 0.068 0 0.018 0.068" rgba="0.8 0.8 0.85 1" friction="0.4 0.01 0.001" '
            'solref="0.015 1"/>'
        )
        cucumber = (
            '<body name="cucumber" mocap="true" pos="0.52 0 0.17">'
            f'<geom name="cucumber" class="object" type="capsule" size="{CUCUMBER_RADIUS_M}" '
            f'fromto="{-CUCUMBER_HALF_M} 0 0 {CUCUMBER_HALF_M} 0 0" rgba="0.2 0.55 0.2 1" '
            'solref="0.015 1" friction="0.4 0.01 0.001"/>'
            "</body>"
        )
        world = free_tool_xml("peeler", TOOL_START, peeler, mass_kg=0.05) + cucumber
        return SceneSpec(worldbody=world, equality=clip_xml("peeler"))

    def reset(self, robot: SimRobot) -> None:
        robot.reset(tcp={"main": pose(TOOL_START)})
        q = (math.cos(self.cucumber_yaw / 2), 0.0, 0.0, math.sin(self.cucumber_yaw / 2))
        self.holder = Holder(robot, "cucumber", self.cucumber_pos, np.array(q))
        self.clip = ToolClip(robot, "peeler", "main")
        self._blade = {robot.model.geom("blade").id}
        self._cucumber = body_geoms(robot, "cucumber")
        self.peeled[:] = False

    def stroke_pose(self, s_m: float, standoff_m: float) -> Transform:
        """TCP pose with the blade ``standoff_m`` above the top line at axial position ``s_m``."""
        T_c = self.holder.T_world_object
        p = T_c.apply(np.array([s_m, 0.0, CUCUMBER_RADIUS_M + TOOL_LENGTH_M + standoff_m]))
        return pose(p, T_c.rotation @ R_DOWN)

    def _blade_gap_m(self, robot: SimRobot) -> float:
        tip = robot.get_state("main").T_world_tcp.apply(np.array([0.0, 0.0, TOOL_LENGTH_M]))
        local = self.holder.T_world_object.inverse().apply(tip)
        return float(math.hypot(local[1], local[2]) - CUCUMBER_RADIUS_M)

    def on_tick(self, robot: SimRobot) -> None:
        t = robot.time_s
        self.holder.update(t)
        self.clip.update()
        force, points = contact_normal_force(robot, self._blade, self._cucumber)
        self.max_contact_force_n = max(self.max_contact_force_n, force)
        if force > 0.5 and self.first_contact_s is None:
            self.first_contact_s = t
        if points and FORCE_BAND_N[0] <= force <= FORCE_BAND_N[1]:
            local = self.holder.T_world_object.inverse().apply(np.array(points))
            idx = np.floor((local[:, 0] + CUCUMBER_HALF_M) / (2 * CUCUMBER_HALF_M) * N_BINS)
            idx = idx[(idx >= 0) & (idx < N_BINS)].astype(int)
            self.peeled[idx] = True
        self._maybe_perturb(robot, t)

    def _maybe_perturb(self, robot: SimRobot, t: float) -> None:
        if self.perturbed_at_s is not None or self.variation == "none":
            return
        if self.variation == "before-contact":
            if (
                self.clip.released
                and self.first_contact_s is None
                and self._blade_gap_m(robot) < 0.025
            ):
                axes = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
                offset = random_offset(self.rng, min_m=0.015, max_m=0.025, axes=axes)
                self.holder.move(HolderMove(t, 0.4, offset))
                self.perturbed_at_s = t
        elif self.first_contact_s is not None:
            if not hasattr(self, "_after_delay"):
                self._after_delay = float(self.rng.uniform(0.5, 2.0))
            if t >= self.first_contact_s + self._after_delay:
                side = random_offset(
                    self.rng, min_m=0.0, max_m=0.01, axes=np.array([[0.0, 1.0, 0.0]])
                )
                offset = np.array([0.0, 0.0, -self.rng.uniform(0.01, 0.02)]) + side
                self.holder.move(HolderMove(t, 0.3, offset))
                self.perturbed_at_s = t

    @property
    def peeled_fraction(self) -> float:
        return float(self.peeled.mean())

    def score(self) -> float:
        return float(min(1.0, self.peeled_fraction / DEMO_FRACTION))

    def info(self) -> dict[str, Any]:
        return {"peeled_fraction": round(self.peeled_fraction, 4), "bins": N_BINS}

    # ------------------------------------------------------------ expert
    def expert(self, robot: SimRobot) -> Iterator[None]:
        cmd = Commander(robot)
        yield from cmd.grasp(("main",), force_n=GRASP_FORCE_N)
        # no waits between the moves: every phase shows in the arm's motion (see move_to; a
        # settle that times out 3-4 mm off the waypoint stood 3 of 20 demonstrations still
        # for 1.3 s, and policies then hovered over the cucumber for the whole episode)
        yield from cmd.move_to({"main": pose(TOOL_START + np.array([0.0, 0.0, 0.06]))},
                               speed_m_s=0.2)
        s0 = -CUCUMBER_HALF_M - 0.012
        yield from cmd.move_to({"main": self.stroke_pose(s0, 0.04)}, speed_m_s=0.2)
        yield from self._stroke(cmd, robot, s0, CUCUMBER_HALF_M + 0.015)

    def _stroke(self, cmd: Commander, robot: SimRobot, s0: float, s1: float) -> Iterator[None]:
        """Descend until the blade bites, then stroke along the axis holding the force."""
        s, standoff = s0, 0.04
        force_f = 0.0
        in_contact = False
        while s < s1:
            force = -robot.get_state("main").wrench_tcp[2]
            force_f += 0.5 * (force - force_f)
            if not in_contact:
                standoff -= 0.02 * cmd.dt
                in_contact = force_f > FORCE_BAND_N[0]
            else:
                rate = float(np.clip(FORCE_GAIN_M_PER_NS * (force_f - TARGET_FORCE_N), -0.03, 0.05))
                standoff += rate * cmd.dt
                s += STROKE_SPEED_M_S * cmd.dt
                if force_f < 0.3:
                    in_contact = False
            standoff = float(np.clip(standoff, -0.03, 0.05))
            cmd.send("main", self.stroke_pose(s, standoff))
            yield
        yield from cmd.move_to({"main": self.stroke_pose(s, 0.05)}, speed_m_s=0.1, settle_s=1.5)
