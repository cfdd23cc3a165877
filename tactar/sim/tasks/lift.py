"""Bimanual lifting: two arms clamp a force-limited paper cup between handles and lift it.

Each arm grasps a flat handle, fingers closing along world x (so the two hands, thin in
that direction, fit side by side); the handles, foam-padded on the cup side (``PAD_*``),
clamp the cup from both sides (world +-y) and
lift it along a quarter-circle curve (up ``LIFT_HEIGHT_M``, forward ``LIFT_FORWARD_M``).
The cup is squeezed when the clamp force (low-pass filtered over 20 ms) exceeds its
``squeeze_n`` (soft cup 4 N, hard cup 8 N). Score as in the paper: lifted along the curve
without squeezing -> 1, squeezed -> 0.5, not lifted or dropped -> 0.

Variations: "before-contact" pushes the cup 1.5-2.5 cm sideways on the table right
before the handles touch it (a hand nudging it); "after-contact" tugs the clamped cup
(a 0.5-0.8 N pull for 0.4 s at a random time during the lift).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar, Literal

import numpy as np

from tactar.errors import ConfigError
from tactar.sim._robot import SimRobot
from tactar.sim._scene import BIMANUAL, SceneSpec
from tactar.sim.tasks._base import (
    R_DOWN,
    Commander,
    SimTask,
    ToolClip,
    body_geoms,
    clip_xml,
    contact_normal_force,
    free_tool_xml,
    pose,
    random_offset,
)

CUP_POS = np.array([0.5, 0.0, 0.045])
CUP_RADIUS_M = 0.035
CUP_HALF_HEIGHT_M = 0.045
CUP_MASS_KG = 0.03
HANDLE_HALF_THICKNESS_M = 0.03  # keeps the two wrists ~13 cm apart
# each handle's cup side is a foam pad on a spring: a few mm of position error change the
# clamp force by a fraction of the squeeze limit (the rigid handle on the stiff arm: ~3 N/mm)
PAD_THICKNESS_M = 0.01
PAD_TRAVEL_M = 0.015
PAD_STIFFNESS_N_PER_M = 250.0
PAD_PRELOAD_M = 0.001
HANDLE_Y_M = 0.15
TCP_Z_M = 0.125  # grasp height of the handles (their lower ends 1.5 cm above the table)
SQUEEZE_N = {"soft": 4.0, "hard": 8.0}
LIFT_HEIGHT_M = 0.12
LIFT_FORWARD_M = 0.06
GRASP_FORCE_N = 20.0
FORCE_GAIN_M_PER_NS = 0.015  # clamp gap rate per N of force error (0.27 s on the pads)
SIDES = {"left": 1.0, "right": -1.0}  # world y of each arm's side
# TCP pointing down, fingers closing along world x: TCP x = -world y, TCP y = -world x
R_LIFT = R_DOWN @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


class LiftTask(SimTask):
    name: ClassVar[str] = "lift"
    objects: ClassVar[tuple[str, ...]] = ("cup",)
    arms = BIMANUAL
    default_seconds: ClassVar[float] = 12.0
    placement_ranges: ClassVar[tuple[tuple[float, float], ...]] = (
        (-0.01, 0.01), (-0.01, 0.01))
    """The cup's offset from ``CUP_POS`` on the table (x, y; m)."""

    def __init__(
        self, *, variation: str = "none", seed: int = 0, cup: Literal["soft", "hard"] = "soft",
        placement: Sequence[float] | None = None,
    ) -> None:
        super().__init__(variation=variation, seed=seed, placement=placement)
        if cup not in SQUEEZE_N:
            raise ConfigError(f"unknown cup {cup!r}; use soft or hard")
        self.cup = cup
        self.squeeze_n = SQUEEZE_N[cup]
        self.cup_start = CUP_POS + np.array([*self.placement, 0.0])
        self.max_clamp_n = 0.0
        self._clamp_f = 0.0
        self.lifted = False
        self.dropped = False

    def scene(self) -> SceneSpec:
        def handle(arm: str) -> str:
            """A flat handle with a foam pad on its cup side (tool x = world -y)."""
            side = SIDES[arm]
            half = PAD_THICKNESS_M / 2
            return (
                f'<geom class="object" type="box" size="{HANDLE_HALF_THICKNESS_M} 0.02 0.065" '
                'pos="0 0 0.045" rgba="0.35 0.35 0.7 1" friction="1 0.02 0.002"/>'
                f'<body name="pad_{arm}" pos="{side * HANDLE_HALF_THICKNESS_M:.4f} 0 0.07">'
                f'<joint name="pad_{arm}" type="slide" axis="{side:g} 0 0" '
                f'range="{-PAD_TRAVEL_M} 0" limited="true" stiffness="{PAD_STIFFNESS_N_PER_M}" '
                f'springref="{PAD_PRELOAD_M}" damping="1.5"/>'
                f'<inertial pos="{side * half:.4f} 0 0" mass="0.005" '
                'diaginertia="1e-6 1e-6 1e-6"/>'
                f'<geom class="object" type="box" size="{half:.4f} 0.02 0.04" '
                f'pos="{side * half:.4f} 0 0" rgba="0.9 0.85 0.5 1" friction="1 0.02 0.002"/>'
                "</body>"
            )

        cup = (
            f'<body name="cup" pos="{CUP_POS[0]} {CUP_POS[1]} {CUP_POS[2]}">'
            '<freejoint name="cup"/>'
            f'<geom name="cup" class="object" type="cylinder" size="{CUP_RADIUS_M} '
            f'{CUP_HALF_HEIGHT_M}" mass="{CUP_MASS_KG}" rgba="0.95 0.95 0.9 1" solref="0.02 1" '
            'friction="0.9 0.02 0.002"/>'
            "</body>"
        )
        world = "".join(
            free_tool_xml(
                f"handle_{arm}",
                np.array([CUP_POS[0], s * HANDLE_Y_M, TCP_Z_M]),
                handle(arm),
                mass_kg=0.05,
                R=R_LIFT,
            )
            for arm, s in SIDES.items()
        )
        equality = "".join(clip_xml(f"handle_{arm}") for arm in SIDES)
        return SceneSpec(
            arms=BIMANUAL,
            worldbody=world + cup,
            equality=equality,
            external_camera=True,
            noslip_iterations=3,  # the clamped cup would otherwise creep out over seconds
        )

    def reset(self, robot: SimRobot) -> None:
        robot.reset(
            tcp={
                arm: pose((CUP_POS[0], s * HANDLE_Y_M, TCP_Z_M), R_LIFT) for arm, s in SIDES.items()
            }
        )
        d, m = robot.data, robot.model
        adr = m.jnt_qposadr[m.joint("cup").id]
        d.qpos[adr : adr + 3] = self.cup_start
        self._cup_body = m.body("cup").id
        self.clips = [ToolClip(robot, f"handle_{arm}", arm) for arm in SIDES]
        self._cup = body_geoms(robot, "cup")
        self._handles = {
            arm: body_geoms(robot, f"handle_{arm}") | body_geoms(robot, f"pad_{arm}")
            for arm in SIDES
        }
        self._push: tuple[float, float, np.ndarray] | None = None

    @property
    def cup_pos(self) -> np.ndarray:
        assert self.robot is not None
        return self.robot.data.xpos[self._cup_body].copy()

    def clamp_forces(self, robot: SimRobot) -> dict[str, float]:
        return {
            arm: contact_normal_force(robot, g, self._cup)[0] for arm, g in self._handles.items()
        }

    def on_tick(self, robot: SimRobot) -> None:
        t = robot.time_s
        for clip in self.clips:
            clip.update()
        forces = self.clamp_forces(robot)
        f = max(forces.values())
        self.max_contact_force_n = max(self.max_contact_force_n, f)
        alpha = min(1.0, robot.control_dt_s / 0.02)
        self._clamp_f += alpha * (f - self._clamp_f)
        self.max_clamp_n = max(self.max_clamp_n, self._clamp_f)
        if min(forces.values()) > 0.2 and self.first_contact_s is None:
            self.first_contact_s = t
        z = self.cup_pos[2]
        if z > self.cup_start[2] + 0.03:
            self.lifted = True
        if self.lifted and z < self.cup_start[2] + 0.01:
            self.dropped = True
        self._perturb(robot, t)

    def _perturb(self, robot: SimRobot, t: float) -> None:
        d = robot.data
        d.xfrc_applied[self._cup_body, :3] = 0.0
        if self.variation == "none":
            return
        if self._push is None and self.perturbed_at_s is None:
            if self.variation == "before-contact" and self.first_contact_s is None:
                gaps = [
                    abs(robot.get_state(a).T_world_tcp.position[1] - self.cup_pos[1])
                    - CUP_RADIUS_M
                    - HANDLE_HALF_THICKNESS_M
                    for a in SIDES
                ]
                if min(gaps) < 0.02:
                    # a sideways nudge along x (the handles close along y)
                    push = random_offset(self.rng, min_m=1.0, max_m=1.0, axes=np.eye(3)[:1])
                    self._push = (t, 0.15, push * self.rng.uniform(0.25, 0.4))
            elif self.variation == "after-contact" and self.lifted:
                if not hasattr(self, "_after_delay"):
                    self._after_delay = t + float(self.rng.uniform(0.2, 1.2))
                if t >= self._after_delay:
                    tug = random_offset(self.rng, min_m=0.5, max_m=0.8, axes=np.eye(3))
                    tug[2] = -abs(tug[2])
                    self._push = (t, 0.4, tug)
            if self._push is not None:
                self.perturbed_at_s = t
        if self._push is not None:
            t0, dur, force = self._push
            if t < t0 + dur:
                d.xfrc_applied[self._cup_body, :3] = force

    def score(self) -> float:
        held = self.robot is not None and min(self.clamp_forces(self.robot).values()) > 0.05
        if not self.lifted or self.dropped or not held:
            return 0.0
        if self.cup_pos[2] < self.cup_start[2] + 0.8 * LIFT_HEIGHT_M:
            return 0.0
        return 0.5 if self.max_clamp_n > self.squeeze_n else 1.0

    def info(self) -> dict[str, Any]:
        return {
            "cup": self.cup,
            "lifted": self.lifted,
            "dropped": self.dropped,
            "max_clamp_force_n": round(self.max_clamp_n, 3),
            "squeeze_limit_n": self.squeeze_n,
            "cup_height_m": round(float(self.cup_pos[2] - self.cup_start[2]), 4),
        }

    # ------------------------------------------------------------ expert
    def expert(self, robot: SimRobot) -> Iterator[None]:
        cmd = Commander(robot)
        yield from cmd.grasp(tuple(SIDES), force_n=GRASP_FORCE_N)
        up = {
            a: pose((CUP_POS[0], s * HANDLE_Y_M, TCP_Z_M + 0.02), R_LIFT) for a, s in SIDES.items()
        }
        yield from cmd.move_to(up, speed_m_s=0.1)  # no timed waits
        cup = self.cup_pos
        near = {
            a: pose(
                (
                    cup[0],
                    cup[1] + s * (CUP_RADIUS_M + HANDLE_HALF_THICKNESS_M + 0.035),
                    TCP_Z_M + 0.02,
                ),
                R_LIFT,
            )
            for a, s in SIDES.items()
        }
        yield from cmd.move_to(near, speed_m_s=0.1)
        yield from self._clamp_and_lift(cmd, robot)

    def _clamp_and_lift(self, cmd: Commander, robot: SimRobot) -> Iterator[None]:
        target_n = 0.4 * self.squeeze_n
        cup0 = self.cup_pos  # where the expert sees the cup before closing in
        gap = {a: 0.035 for a in SIDES}  # handle face -> cup surface, per arm
        contact = {a: False for a in SIDES}
        force_f = {a: 0.0 for a in SIDES}
        s = 0.0  # lift progress 0..1
        settle = 0
        while True:  # lift, then keep holding (and regulating the clamp force) to the end
            forces = {}
            for a, side in SIDES.items():
                st = robot.get_state(a)
                f_world = st.T_world_tcp.rotation @ st.wrench_tcp[:3]
                forces[a] = side * f_world[1]  # pushed back outwards by the cup
                force_f[a] += 0.5 * (forces[a] - force_f[a])
            if not all(contact.values()):
                cup0 = self.cup_pos if s == 0.0 else cup0  # re-aim while the cup can move
                for a in SIDES:
                    if not contact[a]:
                        gap[a] -= 0.02 * cmd.dt
                        contact[a] = force_f[a] > 0.3
            else:
                for a in SIDES:
                    rate = FORCE_GAIN_M_PER_NS * (force_f[a] - target_n)
                    gap[a] += float(np.clip(rate, -0.02, 0.02)) * cmd.dt
                settle += 1
                if settle > round(0.5 / cmd.dt):
                    s = min(1.0, s + cmd.dt / 3.0)
            lift = np.array(
                [
                    LIFT_FORWARD_M * (1 - math.cos(math.pi / 2 * s)),
                    0.0,
                    LIFT_HEIGHT_M * math.sin(math.pi / 2 * s),
                ]
            )
            for a, side in SIDES.items():
                g = float(np.clip(gap[a], -0.02, 0.05))
                y = cup0[1] + side * (CUP_RADIUS_M + HANDLE_HALF_THICKNESS_M + g)
                p = np.array([cup0[0], y, TCP_Z_M + 0.02]) + lift
                cmd.send(a, pose(p, R_LIFT))
            yield
