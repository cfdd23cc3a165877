"""Wiping: grasp an eraser, wipe a handwriting stroke off a curved vase held mid-air.

The vase is a horizontal cylinder (axis along its body x, away from the robot) held by a
mocap "hand". The stroke is a zig-zag of marks over the top arc (-40 .. 40 degrees about
the axis); wiping it needs the eraser to stay normal to the curved surface. The eraser is a
sponge: a grasped handle and a pad on a spring (``PAD_*``), the give a real wiping tool has.
A mark is erased when the pressed pad passes over it while the total eraser-vase normal
force is inside ``FORCE_BAND_N``. Score as in the paper: residue at
the demonstration level (<= 5 % of the marks) -> 1, minor residue (< 1/3) -> 0.5, else 0.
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
    body_geoms,
    contact_normal_force,
    free_tool_xml,
    pedestal_xml,
    pose,
    random_offset,
    rot_x,
)

TOOL_START = np.array([0.42, -0.22, 0.12])
TOOL_LENGTH_M = 0.045  # TCP -> eraser face along TCP z (the pad unpressed)
PAD_THICKNESS_M = 0.012
PAD_TRAVEL_M = 0.03  # how far the pad's spring gives before it bottoms out
PAD_STIFFNESS_N_PER_M = 500.0  # a few mm of error change the force by ~1 N, not by 10
PAD_PRELOAD_M = 0.003  # the spring holds the pad out with 1.5 N
VASE_POS = np.array([0.52, 0.0, 0.17])
VASE_RADIUS_M = 0.07
N_MARKS = 30
MARK_ARC_RAD = math.radians(40.0)
ERASER_HALF_M = (0.02, 0.014)  # eraser face half extents (tool x, y)
ERASE_DEPTH_M = 0.004  # a mark counts as under the face within this distance of its plane
FORCE_BAND_N = (2.0, 20.0)
TARGET_FORCE_N = 8.0  # the middle of the band: margin to lose contact and to slip in the grasp
GRASP_FORCE_N = 25.0
FORCE_GAIN_M_PER_NS = 0.006  # standoff rate per N of force error (0.33 s on the pad)
APPROACH_STANDOFF_M = 0.025  # where the slow (2 cm/s) approach to the surface starts
PASSES = 1
FOLLOW_MARGIN_M = 0.03  # how far past the touched surface a lost contact is searched for


def mark_positions() -> np.ndarray:
    """(N, 3) marks on the vase surface in the vase frame (a zig-zag along the top arc)."""
    phi = np.linspace(-MARK_ARC_RAD, MARK_ARC_RAD, N_MARKS)
    x = 0.008 * np.sin(phi * 9.0)
    return np.stack([x, -VASE_RADIUS_M * np.sin(phi), VASE_RADIUS_M * np.cos(phi)], axis=1)


class WipeTask(SimTask):
    name: ClassVar[str] = "wipe"
    objects: ClassVar[tuple[str, ...]] = ("eraser", "vase")
    default_seconds: ClassVar[float] = 9.0
    placement_ranges: ClassVar[tuple[tuple[float, float], ...]] = (
        (-0.015, 0.015), (-0.015, 0.015), (-0.015, 0.015), (-0.15, 0.15))
    """The vase's offset from ``VASE_POS`` (x, y, z; m) and its yaw (rad)."""

    def __init__(self, *, variation: str = "none", seed: int = 0,
                 placement: Sequence[float] | None = None) -> None:
        super().__init__(variation=variation, seed=seed, placement=placement)
        self.marks = mark_positions()
        self.erased = np.zeros(N_MARKS, dtype=bool)
        self.vase_pos = VASE_POS + self.placement[:3]
        self.vase_yaw = float(self.placement[3])

    def scene(self) -> SceneSpec:
        # a sponge eraser: a rigid handle (grasped) and a pad on a spring along the tool axis
        pad_half = PAD_THICKNESS_M / 2
        handle_half = (TOOL_LENGTH_M - PAD_THICKNESS_M + 0.025) / 2  # from 25 mm behind the TCP
        eraser = (
            f'<geom name="eraser" class="object" type="box" size="0.02 0.014 {handle_half:.5f}" '
            f'pos="0 0 {TOOL_LENGTH_M - PAD_THICKNESS_M - handle_half:.5f}" '
            'rgba="0.9 0.9 0.95 1" friction="0.6 0.01 0.001" solref="0.02 1"/>'
            f'<body name="eraser_pad" pos="0 0 {TOOL_LENGTH_M - PAD_THICKNESS_M:.5f}">'
            f'<joint name="eraser_pad" type="slide" axis="0 0 1" range="{-PAD_TRAVEL_M} 0" '
            f'limited="true" stiffness="{PAD_STIFFNESS_N_PER_M}" springref="{PAD_PRELOAD_M}" '
            'damping="3"/>'
            f'<inertial pos="0 0 {pad_half:.5f}" mass="0.005" diaginertia="1e-6 1e-6 1e-6"/>'
            f'<geom name="eraser_pad" class="object" type="box" '
            f'size="{ERASER_HALF_M[0]} {ERASER_HALF_M[1]} {pad_half:.5f}" pos="0 0 {pad_half:.5f}" '
            'rgba="0.95 0.75 0.8 1" friction="0.6 0.01 0.001" solref="0.02 1"/></body>'
        )
        sites = "".join(
            f'<site name="mark{i}" pos="{p[0]:.5f} {p[1]:.5f} {p[2]:.5f}" size="0.004" '
            f'rgba="0.05 0.05 0.6 1"/>'
            for i, p in enumerate(self.marks)
        )
        vase = (
            '<body name="vase" mocap="true" pos="0.52 0 0.17">'
            f'<geom name="vase" class="object" type="cylinder" size="{VASE_RADIUS_M} 0.08" '
            'quat="0.7071068 0 0.7071068 0" rgba="0.75 0.55 0.35 1" solref="0.02 1" '
            'friction="0.6 0.01 0.001"/>'
            f"{sites}</body>"
        )
        world = (
            free_tool_xml("eraser", TOOL_START, eraser, mass_kg=0.03)
            + pedestal_xml("pedestal", TOOL_START[:2], TOOL_START[2] - TOOL_LENGTH_M)
            + vase
        )
        return SceneSpec(worldbody=world)

    def reset(self, robot: SimRobot) -> None:
        robot.reset(tcp={"main": pose(TOOL_START)})
        q = (math.cos(self.vase_yaw / 2), 0.0, 0.0, math.sin(self.vase_yaw / 2))
        self.holder = Holder(robot, "vase", self.vase_pos, np.array(q))
        self._eraser = body_geoms(robot, "eraser") | body_geoms(robot, "eraser_pad")
        self._vase = body_geoms(robot, "vase")
        self._site0 = robot.model.site("mark0").id
        self._pad_body = robot.model.body("eraser_pad").id
        self.erased[:] = False
        robot.model.site_rgba[self._site0 : self._site0 + N_MARKS, 3] = 1.0

    # ------------------------------------------------------------ geometry
    def surface_pose(self, phi: float, standoff_m: float, T_v: Transform | None = None) -> Any:
        """TCP pose with the eraser face ``standoff_m`` off the surface at arc angle ``phi``
        of the vase at ``T_v`` (default: where it is now)."""
        T_v = self.holder.T_world_object if T_v is None else T_v
        n_v = np.array([0.0, -math.sin(phi), math.cos(phi)])
        p_v = (VASE_RADIUS_M + TOOL_LENGTH_M + standoff_m) * n_v
        R = T_v.rotation @ rot_x(phi) @ R_DOWN
        return pose(T_v.apply(p_v), R)

    def _tool_gap_m(self, robot: SimRobot) -> float:
        st = robot.get_state("main")
        face = st.T_world_tcp.apply(np.array([0.0, 0.0, TOOL_LENGTH_M]))
        local = self.holder.T_world_object.inverse().apply(face)
        return float(math.hypot(local[1], local[2]) - VASE_RADIUS_M)

    # ------------------------------------------------------------ per tick
    def on_tick(self, robot: SimRobot) -> None:
        t = robot.time_s
        self.holder.update(t)
        force, points = contact_normal_force(robot, self._eraser, self._vase)
        self.max_contact_force_n = max(self.max_contact_force_n, force)
        if force > 0.5 and self.first_contact_s is None:
            self.first_contact_s = t
        if points and FORCE_BAND_N[0] <= force <= FORCE_BAND_N[1]:
            # marks under the pressed pad face (pad frame: face at z = PAD_THICKNESS_M)
            d = robot.data
            T_pad = Transform(position=d.xpos[self._pad_body], quat_wxyz=d.xquat[self._pad_body])
            local = T_pad.inverse().apply(self.holder.T_world_object.apply(self.marks))
            under = (
                (np.abs(local[:, 0]) <= ERASER_HALF_M[0])
                & (np.abs(local[:, 1]) <= ERASER_HALF_M[1])
                & (np.abs(local[:, 2] - PAD_THICKNESS_M) <= ERASE_DEPTH_M)
            )
            newly = under & ~self.erased
            for i in np.flatnonzero(newly):
                robot.model.site_rgba[self._site0 + i, 3] = 0.0
            self.erased |= newly
        self._maybe_perturb(robot, t)

    def _maybe_perturb(self, robot: SimRobot, t: float) -> None:
        if self.perturbed_at_s is not None or self.variation == "none":
            return
        if self.variation == "before-contact":
            if self.first_contact_s is None and self._tool_gap_m(robot) < 0.03:
                offset = random_offset(self.rng, min_m=0.02, max_m=0.03, axes=np.eye(3))
                self.holder.move(HolderMove(t, 0.4, offset))
                self.perturbed_at_s = t
        elif self.first_contact_s is not None:
            if not hasattr(self, "_after_delay"):
                self._after_delay = float(self.rng.uniform(0.5, 2.0))
            if t >= self.first_contact_s + self._after_delay:
                n = (
                    self.holder.T_world_object.position
                    - robot.get_state("main").T_world_tcp.position
                )
                n /= np.linalg.norm(n)
                side = random_offset(self.rng, min_m=0.0, max_m=0.01, axes=np.eye(3))
                offset = n * self.rng.uniform(0.015, 0.025) + side
                self.holder.move(HolderMove(t, 0.3, offset))
                self.perturbed_at_s = t

    # ------------------------------------------------------------ scoring
    @property
    def residue(self) -> float:
        return float(1.0 - self.erased.mean())

    def score(self) -> float:
        if self.residue <= 0.05:
            return 1.0
        if self.residue < 1.0 / 3.0:
            return 0.5
        return 0.0

    def info(self) -> dict[str, Any]:
        return {"residue": round(self.residue, 4), "marks": N_MARKS}

    # ------------------------------------------------------------ expert
    def expert(self, robot: SimRobot) -> Iterator[None]:
        cmd = Commander(robot)
        yield from cmd.grasp(("main",), force_n=GRASP_FORCE_N)
        lift = pose(TOOL_START + np.array([0.0, 0.0, 0.08]))
        # no waits between the moves: every phase shows in the arm's motion (see move_to)
        yield from cmd.move_to({"main": lift}, speed_m_s=0.2)
        phi0 = MARK_ARC_RAD + math.radians(8)  # start on the robot's -y side of the arc
        start = self.surface_pose(phi0, APPROACH_STANDOFF_M)
        yield from cmd.move_to({"main": start}, speed_m_s=0.2)
        yield from self._wipe(cmd, robot, phi0)

    def _wipe(self, cmd: Commander, robot: SimRobot, phi0: float) -> Iterator[None]:
        """Sweep the arc once from ``phi0`` to ``-phi0``, regulating the normal force from the
        TCP wrench. One pass erases the stroke; its phase is then where the eraser is on the
        arc (a back-and-forth wipe's pass count would be invisible to a policy)."""
        standoff = APPROACH_STANDOFF_M
        phi = phi0
        direction = -1.0
        passes = 0
        omega = 0.05 / VASE_RADIUS_M  # 5 cm/s along the surface
        force_f = 0.0
        in_contact = False
        # from the first touch on, the arc is the vase's where it was touched: a vase that
        # moves after it is followed through the force alone (lost contact: press on at 2 cm/s),
        # as a fast policy fed the force can, not through its tracked pose jumping with it
        touched: Transform | None = None
        while passes < PASSES:
            force = -robot.get_state("main").wrench_tcp[2]  # pressing the eraser face
            force_f += 0.5 * (force - force_f)
            if not in_contact:
                standoff -= 0.02 * cmd.dt  # approach at 2 cm/s until the eraser touches
                in_contact = force_f > FORCE_BAND_N[0]
            else:
                rate = float(np.clip(FORCE_GAIN_M_PER_NS * (force_f - TARGET_FORCE_N), -0.02, 0.05))
                standoff += rate * cmd.dt
                phi += direction * omega * cmd.dt
                if force_f < 0.3:
                    in_contact = False  # lost contact (perturbation): search again
                if abs(phi) >= phi0 and np.sign(phi) == direction:
                    direction = -direction
                    passes += 1
            # below the touched surface by more than the pad gives: where the vase moved away
            # (up to 25 mm and 10 mm aside) the eraser must follow it past its old surface
            standoff = float(np.clip(standoff, -PAD_TRAVEL_M - FOLLOW_MARGIN_M, 0.05))
            if in_contact and touched is None:
                touched = self.holder.T_world_object
            cmd.send("main", self.surface_pose(phi, standoff, touched))
            yield
        yield from cmd.move_to({"main": self.surface_pose(phi, 0.05, touched)}, speed_m_s=0.1,
                               settle_s=1.5)
