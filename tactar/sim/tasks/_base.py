"""What every simulated task shares: objects held by a moving "hand", perturbations, scoring.

A task builds its scene, places the robot and objects at reset, updates the holders and
its score accumulators after every control tick, and provides a scripted expert that
drives the arms only through the teleoperator's interface (``set_tcp_target``,
``set_gripper``, ``get_state``), reacting to the measured TCP wrench.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from tactar.errors import ConfigError
from tactar.geometry import Transform, matrix_to_quat
from tactar.robot import GripperCommand
from tactar.sim._robot import SimRobot
from tactar.sim._scene import SINGLE_ARM, ArmMount, SceneSpec

Array = NDArray[np.float64]
Variation = Literal["none", "before-contact", "after-contact"]
VARIATIONS: tuple[str, ...] = ("none", "before-contact", "after-contact")

# TCP pointing straight down, TCP x along world x (the home orientation).
R_DOWN = np.diag([1.0, -1.0, -1.0])


def rot_x(angle_rad: float) -> Array:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> Array:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def pose(position: Array | tuple[float, ...], R: Array = R_DOWN) -> Transform:
    return Transform(position=np.asarray(position, dtype=np.float64), quat_wxyz=matrix_to_quat(R))


def _f(v: Array | tuple[float, ...]) -> str:
    return " ".join(f"{x:.6g}" for x in np.atleast_1d(np.asarray(v, dtype=float)))


def free_tool_xml(name: str, pos: Array, geoms: str, *, mass_kg: float, R: Array = R_DOWN) -> str:
    """A free body in the TCP-aligned tool frame (z down, the working end along +z):
    its frame is the TCP frame when grasped, orientation ``R`` at the start."""
    return (
        f'<body name="{name}" pos="{_f(pos)}" quat="{_f(matrix_to_quat(R))}">'
        f'<freejoint name="{name}"/>'
        f'<inertial pos="0 0 0.01" mass="{mass_kg}" diaginertia="2e-5 2e-5 1e-5"/>'
        f"{geoms}</body>"
    )


def pedestal_xml(name: str, xy: Array, top_z: float) -> str:
    return (
        f'<geom name="{name}" type="box" size="0.03 0.03 {top_z / 2:.5f}" '
        f'pos="{xy[0]:.5f} {xy[1]:.5f} {top_z / 2:.5f}" rgba="0.4 0.4 0.45 1" contype="1" '
        f'conaffinity="7"/>'
    )


@dataclass
class HolderMove:
    """A smooth displacement of a held object: ``offset`` (m, world) over ``duration_s``."""

    start_s: float
    duration_s: float
    offset: Array


class Holder:
    """A mocap body standing in for the human hand that holds an object mid-air."""

    def __init__(self, robot: SimRobot, body: str, position: Array, quat_wxyz: Array) -> None:
        self._robot = robot
        mocap_id = robot.model.body(body).mocapid[0]
        if mocap_id < 0:
            raise ValueError(f"body {body!r} is not a mocap body")
        self._id = int(mocap_id)
        self.base = np.asarray(position, dtype=np.float64).copy()
        self.quat = np.asarray(quat_wxyz, dtype=np.float64).copy()
        self.moves: list[HolderMove] = []
        self._apply(self.base)

    def move(self, move: HolderMove) -> None:
        self.moves.append(move)

    def offset_at(self, t: float) -> Array:
        out = np.zeros(3)
        for mv in self.moves:
            s = np.clip((t - mv.start_s) / mv.duration_s, 0.0, 1.0)
            out += mv.offset * (0.5 - 0.5 * math.cos(math.pi * s))
        return out

    def update(self, t: float) -> None:
        self._apply(self.base + self.offset_at(t))

    def _apply(self, p: Array) -> None:
        self._robot.data.mocap_pos[self._id] = p
        self._robot.data.mocap_quat[self._id] = self.quat

    @property
    def T_world_object(self) -> Transform:
        d = self._robot.data
        return Transform(
            position=d.mocap_pos[self._id].copy(), quat_wxyz=d.mocap_quat[self._id].copy()
        )


def stratified_placements(n: int, dims: int, seed: int = 0) -> Array:
    """``n`` start placements for ``dims`` placement dimensions as unit coordinates
    (``SimTask(placement=row)``), a Latin hypercube: each dimension's range is cut into
    ``n`` equal strata and every stratum holds exactly one placement (where in it: random).

    Demonstrations drawn at random leave parts of the range bare (20 random wipe vases put
    2 above +0.1 rad of yaw, this 3); a lab spreads the objects of its demonstrations over
    the workspace, which is what this does."""
    if n < 1 or dims < 0:
        raise ConfigError(f"stratified placements need n >= 1 and dims >= 0, got {n}, {dims}")
    rng = np.random.default_rng([seed, 0x9A5E])
    strata = np.stack([rng.permutation(n) for _ in range(dims)], axis=1).reshape(n, dims)
    return (strata + rng.uniform(size=(n, dims))) / n


def random_offset(rng: np.random.Generator, *, min_m: float, max_m: float, axes: Array) -> Array:
    """A random displacement with length in [min_m, max_m] in the span of ``axes`` (k, 3)."""
    axes = np.atleast_2d(axes)
    v = axes.T @ rng.normal(size=axes.shape[0])
    v /= max(float(np.linalg.norm(v)), 1e-9)
    return v * rng.uniform(min_m, max_m)


class SimTask(abc.ABC):
    """One scored scene.

    Args:
        variation: "none", "before-contact" or "after-contact" (the holder moves the object
            by a random offset at a random time before / after the tool's first contact).
        seed: seeds the initial object pose and the perturbation.
        placement: where in :attr:`placement_ranges` the objects start, as one unit
            coordinate in [0, 1] per range (:func:`stratified_placements`); None: drawn from
            ``seed``. The perturbation is the seed's either way.
    """

    name: ClassVar[str]
    arms: ClassVar[tuple[ArmMount, ...]] = SINGLE_ARM
    default_seconds: ClassVar[float] = 10.0
    objects: ClassVar[tuple[str, ...]] = ()
    """The bodies whose poses a tracker on a real rig (motion capture, fiducials) would
    give: recorded as ``/object/<name>/pose``, exported as ``<name>_object_pose``."""
    placement_ranges: ClassVar[tuple[tuple[float, float], ...]] = ()
    """(low, high) of each start-placement dimension, in the task's units (m, rad): what
    :attr:`placement` is drawn from."""

    def __init__(self, *, variation: str = "none", seed: int = 0,
                 placement: Sequence[float] | None = None) -> None:
        if variation not in VARIATIONS:
            raise ConfigError(
                f"unknown variation {variation!r}; use one of {', '.join(VARIATIONS)}"
            )
        self.variation = variation
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        low, high = (np.array([r[i] for r in self.placement_ranges]) for i in (0, 1))
        drawn = self.rng.uniform(low, high)  # drawn either way: the same perturbation after it
        self.placement: Array = drawn if placement is None else low + (high - low) * (
            self._unit(placement))
        self.robot: SimRobot | None = None
        self.max_contact_force_n = 0.0
        self.first_contact_s: float | None = None
        self.perturbed_at_s: float | None = None

    def _unit(self, placement: Sequence[float]) -> Array:
        u = np.asarray(placement, dtype=float)
        if u.shape != (len(self.placement_ranges),) or not np.all((u >= 0) & (u <= 1)):
            raise ConfigError(
                f"{self.name}: a placement is {len(self.placement_ranges)} unit coordinates in "
                f"[0, 1], got {list(np.atleast_1d(u))}")
        return u

    @abc.abstractmethod
    def scene(self) -> SceneSpec:
        """Arms plus this task's objects."""

    @abc.abstractmethod
    def reset(self, robot: SimRobot) -> None:
        """Place arms and objects; called once the robot is built from :meth:`scene`."""

    @abc.abstractmethod
    def on_tick(self, robot: SimRobot) -> None:
        """Advance holders and score accumulators (after every control tick)."""

    @abc.abstractmethod
    def score(self) -> float:
        """Task score in [0, 1]."""

    @abc.abstractmethod
    def expert(self, robot: SimRobot) -> Iterator[None]:
        """Scripted expert: a generator advanced once per expert step (see ``EXPERT_HZ``)."""

    def info(self) -> dict[str, Any]:
        """Task-specific metrics for the run summary (JSON-able)."""
        return {}

    def object_poses(self) -> dict[str, Transform]:
        """Poses of :attr:`objects` in the robot world frame, now (hold the robot lock or
        call from the simulation thread)."""
        robot = self.robot
        if robot is None:
            return {}
        d = robot.data
        out = {}
        for name in self.objects:
            bid = robot.model.body(name).id
            out[name] = Transform(position=d.xpos[bid].copy(), quat_wxyz=d.xquat[bid].copy())
        return out

    def attach(self, robot: SimRobot) -> None:
        self.robot = robot
        self.reset(robot)
        robot.add_tick_callback(self.on_tick)


EXPERT_HZ = 62.5  # every 2nd control tick at the default 125 Hz (teleop rate)


class Commander:
    """Expert-side helper: a smoothly moving TCP target per arm, sent every expert step."""

    def __init__(self, robot: SimRobot) -> None:
        self.robot = robot
        self.dt = 1.0 / EXPERT_HZ
        self.cmd = {a: robot.get_state(a).T_world_tcp for a in robot.arm_names}

    def send(self, arm: str, T: Transform) -> None:
        accepted = self.robot.set_tcp_target(arm, T)
        self.cmd[arm] = accepted if accepted is not None else self.robot.get_state(arm).T_world_tcp

    def move_to(
        self,
        targets: dict[str, Transform],
        *,
        speed_m_s: float = 0.15,
        tol_m: float = 0.003,
        settle_s: float = 0.0,
    ) -> Iterator[None]:
        """Straight-line moves of each arm's target to ``targets`` (all arms in step), then
        up to ``settle_s`` of waiting until every TCP is within ``tol_m`` of its target.

        A wait ended by a timer is a phase a policy cannot see (the arm stands still for a
        varying time, longest when a DART push holds it off the target): so none by
        default; only a move that nothing follows (an episode's last) may settle."""
        start = {a: self.cmd[a] for a in targets}
        dist = max(
            float(np.linalg.norm(T.position - start[a].position)) for a, T in targets.items()
        )
        ang = max(float(_angle(T, start[a])) for a, T in targets.items())
        n = max(1, math.ceil(max(dist / speed_m_s, ang / 0.8) / self.dt))
        for k in range(1, n + 1):
            s = k / n
            for a, T in targets.items():
                self.send(a, interpolate(start[a], T, s))
            yield
        for _ in range(round(settle_s / self.dt)):
            if all(
                np.linalg.norm(self.robot.get_state(a).T_world_tcp.position - T.position) < tol_m
                for a, T in targets.items()
            ):
                break
            yield

    def grasp(self, arms: tuple[str, ...], *, force_n: float) -> Iterator[None]:
        """Close with a force limit until "stable closed" (force >= 15 N or steady width)."""
        for a in arms:
            self.robot.set_gripper(a, GripperCommand(width_m=0.0, max_force_n=force_n))
        widths: dict[str, list[float]] = {a: [] for a in arms}
        for _ in range(round(2.0 / self.dt)):
            yield
            stable = True
            for a in arms:
                st = self.robot.get_state(a)
                widths[a].append(st.gripper_width_m)
                w = widths[a][-15:]
                steady = len(w) == 15 and max(w) - min(w) < 1e-3
                stable &= steady and st.gripper_force_n >= min(15.0, 0.6 * force_n)
            if stable:
                return

    def wait(self, seconds: float) -> Iterator[None]:
        for _ in range(round(seconds / self.dt)):
            yield


def _angle(T1: Transform, T2: Transform) -> float:
    from tactar.geometry import quat_angle

    return float(quat_angle(T1.quat_wxyz, T2.quat_wxyz))


def interpolate(T0: Transform, T1: Transform, s: float) -> Transform:
    from tactar.geometry import quat_slerp

    return Transform(
        position=(1 - s) * T0.position + s * T1.position,
        quat_wxyz=quat_slerp(T0.quat_wxyz, T1.quat_wxyz, s),
    )


def contact_normal_force(
    robot: SimRobot, geoms_a: set[int], geoms_b: set[int]
) -> tuple[float, list[Array]]:
    """Total normal force (N) between two geom sets and the contact points (world)."""
    import mujoco

    m, d = robot.model, robot.data
    total = 0.0
    points: list[Array] = []
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if (g1 in geoms_a and g2 in geoms_b) or (g1 in geoms_b and g2 in geoms_a):
            mujoco.mj_contactForce(m, d, i, f6)
            total += abs(float(f6[0]))
            points.append(c.pos.copy())
    return total, points


def body_geoms(robot: SimRobot, body: str) -> set[int]:
    bid = robot.model.body(body).id
    return {g for g in range(robot.model.ngeom) if robot.model.geom_bodyid[g] == bid}


def clip_xml(tool: str) -> str:
    """A weld holding a tool in its stand until the gripper has it (see :class:`ToolClip`)."""
    return f'<weld name="{tool}_clip" body1="world" body2="{tool}" solref="0.005 1"/>'


class ToolClip:
    """Releases a tool's stand weld once both fingers squeeze it with >= ``release_force_n``."""

    def __init__(
        self, robot: SimRobot, tool: str, arm: str, *, release_force_n: float = 10.0
    ) -> None:
        self._robot = robot
        self._eq = robot.model.equality(f"{tool}_clip").id
        self._body = robot.model.body(tool).id
        self._arm = arm
        self._release_force_n = release_force_n
        robot.data.eq_active[self._eq] = 1

    @property
    def released(self) -> bool:
        return not bool(self._robot.data.eq_active[self._eq])

    def update(self) -> None:
        if self.released:
            return
        h = self._robot.arm_handles(self._arm)
        force = abs(float(self._robot.data.actuator_force[h.grip_act]))
        if self._body in h.payload and force >= self._release_force_n:
            self._robot.data.eq_active[self._eq] = 0
