"""The simulated robot: Panda arms in MuJoCo behind the :class:`tactar.robot.Robot` interface."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from tactar.geometry import Transform, quat_to_matrix
from tactar.robot import ArmState, GripperCommand, Robot, TwinPoses, TwinScene
from tactar.sim import _panda
from tactar.sim._ik import ArmIK, rotation_error
from tactar.sim._safety import SafetyLimits, WarningLimiter, Workspace, filter_target
from tactar.sim._scene import PHYSICS_DT_S, SceneSpec, build_model
from tactar.sim._twin import TwinSampler
from tactar.sim._wrench import contact_wrench, held_bodies

log = logging.getLogger("tactar.sim")
Array = NDArray[np.float64]
TickCallback = Callable[["SimRobot"], None]

GRIPPER_SPEED_M_S = 0.1


def _norm(v: Array) -> float:
    return math.sqrt(float(v @ v))


MAX_JOINT_LAG_RAD = 0.15  # commanded joints stay this close to the measured ones (no windup)


@dataclass
class _Arm:
    """Indices into the model and the controller state of one arm."""

    name: str
    ik: ArmIK
    joint_act: NDArray[np.int64]
    grip_act: int
    finger_qpos: NDArray[np.int64]
    tcp_site: int
    finger_a: int
    finger_b: int
    ee_bodies: set[int]
    arm_bodies: set[int]
    pad_geoms: tuple[int, int]
    workspace: Workspace
    q_cmd: Array = field(default_factory=lambda: np.zeros(7))
    target: Transform | None = None
    target_rot: Array = field(default_factory=lambda: np.eye(3))
    sp_pos: Array = field(default_factory=lambda: np.zeros(3))
    sp_rot: Array = field(default_factory=lambda: np.eye(3))
    sp_vel: Array = field(default_factory=lambda: np.zeros(3))
    holding: bool = True
    grip_width_cmd: float = 2 * _panda.FINGER_MAX_M
    grip_ctrl: float = 2 * _panda.FINGER_MAX_M
    wrench: Array = field(default_factory=lambda: np.zeros(6))
    payload: set[int] = field(default_factory=set)
    hold_pending: bool = False
    """A hold was asked for; the next control tick latches the joints where they are."""
    measured: _Measured | None = None
    """The newest measurement, published by every tick (read without the physics lock)."""


@dataclass(frozen=True)
class _Measured:
    """What the sensors of one arm read at the end of a control tick."""

    time_ns: int
    T_world_tcp: Transform
    gripper_width_m: float
    gripper_force_n: float
    wrench_tcp: Array
    joints: Array
    """Arm joints then fingers, as :meth:`SimRobot.joint_state` names them."""


class SimRobot(Robot):
    """One or two simulated Panda arms with gel-pad grippers.

    Two ways to run it:

    * synchronous: call :meth:`step` (scripts, policies, tests); simulated time advances
      only there;
    * real time: :meth:`start` runs the physics on a background thread paced by the wall
      clock (the teleop server); :meth:`close` stops it.

    Physics runs at 500 Hz; the controller (target safety, setpoint rate limits,
    differential IK, joint position commands) at ``control_hz``. Times in :class:`ArmState`
    are simulated time in ns.

    Commands and state never wait for the physics: ``set_tcp_target``, ``set_gripper`` and
    ``hold`` only exchange values under a small command lock (the next control tick applies
    them), and while the real-time thread runs ``get_state`` and ``joint_state`` return
    what the last tick measured. ``lock`` guards ``model`` / ``data`` for whoever touches
    them directly (tasks, sensors, scripts).

    Args:
        scene: what to simulate (default: one arm "main" on a table).
        control_hz: controller rate; physics substeps = 500 / control_hz.
        limits: jump guard and setpoint speed limits.
        wrench_noise_n: standard deviation of noise added to the force estimate (N;
            torque noise is a tenth of it, N m).
        target_smoothing_s: time constant of the first-order filter between the accepted
            target and the controller setpoint (targets come at 10-60 Hz); 0 disables it.
        seed: seed of that noise.
    """

    def __init__(
        self,
        scene: SceneSpec | None = None,
        *,
        control_hz: float = 125.0,
        limits: SafetyLimits | None = None,
        wrench_noise_n: float = 0.0,
        target_smoothing_s: float = 0.03,
        seed: int = 0,
    ) -> None:
        self.scene = scene or SceneSpec()
        self.model = build_model(self.scene)
        self.data = mujoco.MjData(self.model)
        self.limits = limits or SafetyLimits()
        self.target_smoothing_s = target_smoothing_s
        self.warnings = WarningLimiter()
        self.substeps = max(1, round(1.0 / (control_hz * PHYSICS_DT_S)))
        self.control_dt_s = self.substeps * PHYSICS_DT_S
        self.lock = threading.RLock()
        self._cmd_lock = threading.Lock()  # never held while taking self.lock
        self._rng = np.random.default_rng(seed)
        self._wrench_noise_n = wrench_noise_n
        self._arms = {
            m.name: self._make_arm(m.name, np.asarray(m.base_pos)) for m in self.scene.arms
        }
        self._callbacks: list[TickCallback] = []
        self._twin: TwinSampler | None = None
        self._twin_poses: TwinPoses | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._connected = False
        self._closed = False
        self._bad_steps = 0
        self.realtime_factor = 1.0
        arm0 = next(iter(self._arms.values()))
        gain = self.model.actuator_gainprm[arm0.joint_act, 0]
        self._kv_over_kp = -self.model.actuator_biasprm[arm0.joint_act, 2] / gain
        self.reset()

    # ------------------------------------------------------------------ setup
    def _make_arm(self, name: str, base_pos: Array) -> _Arm:
        m = self.model
        p = f"{name}/"
        body = {n: m.body(f"{p}{n}").id for n in ("hand", "finger_a", "finger_b")}
        arm_bodies = {m.body(f"{p}link{i}").id for i in range(1, 8)} | {m.body(f"{p}base").id}
        return _Arm(
            name=name,
            ik=ArmIK(m, p),
            joint_act=np.array([m.actuator(f"{p}joint{i + 1}").id for i in range(7)]),
            grip_act=m.actuator(f"{p}gripper").id,
            finger_qpos=np.array([m.joint(f"{p}finger_{s}").qposadr[0] for s in "ab"]),
            tcp_site=m.site(f"{p}tcp").id,
            finger_a=body["finger_a"],
            finger_b=body["finger_b"],
            ee_bodies=set(body.values()),
            arm_bodies=arm_bodies | set(body.values()),
            pad_geoms=(m.geom(f"{p}pad_a").id, m.geom(f"{p}pad_b").id),
            workspace=Workspace.for_base(base_pos),
        )

    def reset(
        self,
        *,
        tcp: dict[str, Transform] | None = None,
        gripper_width_m: float = 2 * _panda.FINGER_MAX_M,
    ) -> None:
        """Back to the initial state; arms at the home posture, or solved to ``tcp`` poses."""
        with self.lock:
            mujoco.mj_resetData(self.model, self.data)
            for arm in self._arms.values():
                q = _panda.Q_HOME.copy()
                if tcp and arm.name in tcp:
                    T = tcp[arm.name]
                    q = arm.ik.solve(q, T.position, T.rotation)
                self.data.qpos[arm.ik.qpos_adr] = q
                self.data.qpos[arm.finger_qpos] = gripper_width_m / 2
                self.data.ctrl[arm.joint_act] = q
                self.data.ctrl[arm.grip_act] = gripper_width_m
                arm.q_cmd = q.copy()
                arm.grip_width_cmd = arm.grip_ctrl = gripper_width_m
                self._model_set_force_limit(arm, 25.0)
                arm.target = None
                arm.wrench = np.zeros(6)
                arm.payload = set()
            mujoco.mj_forward(self.model, self.data)
            for arm in self._arms.values():
                self._hold(arm)
                arm.measured = self._measure(arm)
            if self._twin is not None:
                self._twin_poses = self._twin.sample(self.data, self.time_ns)

    def add_tick_callback(self, callback: TickCallback) -> None:
        """Call ``callback(robot)`` after every control tick (under the robot lock)."""
        self._callbacks.append(callback)

    def remove_tick_callback(self, callback: TickCallback) -> None:
        if callback in self._callbacks:
            self._callbacks.remove(callback)

    # ------------------------------------------------------------------ Robot API
    @property
    def arm_names(self) -> tuple[str, ...]:
        return tuple(self._arms)

    def connect(self) -> None:
        if self._closed:
            raise RuntimeError("SimRobot was closed; create a new one")
        self._connected = True
        with self.lock:
            for arm in self._arms.values():
                self._hold(arm)

    def close(self) -> None:
        self.stop()
        if self._closed:
            return
        with self.lock:
            for arm in self._arms.values():
                self._hold(arm)
        self._connected = False
        self._closed = True

    def _measurement(self, a: _Arm) -> _Measured:
        """The last tick's measurement in real time, a fresh one otherwise."""
        measured = a.measured
        if self.running and measured is not None:
            return measured
        with self.lock:
            return self._measure(a)

    def get_state(self, arm: str) -> ArmState:
        a = self._arm(arm)
        m = self._measurement(a)
        wrench = m.wrench_tcp.copy()
        if self._wrench_noise_n > 0:
            scale = np.array([1, 1, 1, 0.1, 0.1, 0.1]) * self._wrench_noise_n
            wrench = wrench + self._rng.normal(0.0, 1.0, 6) * scale
        with self._cmd_lock:
            target, holding = a.target, a.holding
        return ArmState(
            time_ns=m.time_ns,
            T_world_tcp=m.T_world_tcp,
            wrench_tcp=wrench,
            gripper_width_m=m.gripper_width_m,
            gripper_force_n=m.gripper_force_n,
            T_world_target=target,
            holding=holding,
        )

    def set_tcp_target(self, arm: str, T_world_target: Transform) -> Transform | None:
        a = self._arm(arm)
        measured_tcp = self._measurement(a).T_world_tcp
        with self._cmd_lock:
            reference = measured_tcp if a.holding or a.target is None else a.target
            accepted = filter_target(
                T_world_target,
                reference=reference,
                workspace=a.workspace,
                limits=self.limits,
                arm=a.name,
                warner=self.warnings,
            )
            if accepted is None:
                if not a.holding:  # latch the hold pose once; a stream of rejects keeps it
                    self._request_hold(a)
                return None
            a.target = accepted
            a.target_rot = quat_to_matrix(accepted.quat_wxyz)
            a.holding = False
            a.hold_pending = False
            return accepted

    def set_gripper(self, arm: str, command: GripperCommand) -> None:
        a = self._arm(arm)
        width = float(command.width_m)
        force = float(command.max_force_n)
        if not (np.isfinite(width) and np.isfinite(force)):
            log.warning("arm %s: non-finite gripper command ignored", a.name)
            return
        with self._cmd_lock:
            a.grip_width_cmd = float(np.clip(width, 0.0, 2 * _panda.FINGER_MAX_M))
            self._model_set_force_limit(a, float(np.clip(force, 1.0, 70.0)))

    def hold(self, arm: str) -> None:
        """Stop at once: no target from now on; the next control tick (<= 8 ms) latches
        the joint commands where the joints are."""
        a = self._arm(arm)
        with self._cmd_lock:
            self._request_hold(a)

    # ------------------------------------------------------------------ simulation
    @property
    def time_ns(self) -> int:
        return round(self.data.time * 1e9)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def step(self, seconds: float | None = None, *, ticks: int | None = None) -> None:
        """Advance the simulation synchronously by ``seconds`` (rounded to control ticks)
        or by ``ticks`` control ticks (default one)."""
        if self._thread is not None:
            raise RuntimeError("SimRobot is running in real time; step() is for synchronous use")
        n = (
            ticks
            if ticks is not None
            else (1 if seconds is None else round(seconds / self.control_dt_s))
        )
        for _ in range(max(0, n)):
            with self.lock:
                self._tick()

    def start(self, *, realtime_factor: float = 1.0) -> None:
        """Run the physics on a background thread at ``realtime_factor`` x wall clock."""
        if self._thread is not None:
            return
        if not self._connected:
            self.connect()
        self.realtime_factor = realtime_factor
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="tactar-sim", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the real-time thread (the arms hold); :meth:`step` works again afterwards."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None

    def _run(self) -> None:
        t_wall0 = time.perf_counter()
        t_sim0 = self.data.time
        while not self._stop.is_set():
            with self.lock:
                self._tick()
                sim_elapsed = self.data.time - t_sim0
            wall_due = t_wall0 + sim_elapsed / self.realtime_factor
            lag = time.perf_counter() - wall_due
            if lag < 0:
                time.sleep(-lag)
            elif lag > 0.2:  # fell behind (slow machine): resynchronise instead of rushing
                t_wall0 = time.perf_counter()
                t_sim0 = self.data.time

    # ------------------------------------------------------------------ internals
    def _arm(self, name: str) -> _Arm:
        try:
            return self._arms[name]
        except KeyError:
            raise KeyError(
                f"unknown arm {name!r}; this robot has {', '.join(self._arms)}"
            ) from None

    def arm_handles(self, name: str) -> _Arm:
        """Model indices of an arm (for tasks and sensors inside tactar.sim)."""
        return self._arm(name)

    def contact_force_n(self, arm: str) -> float:
        """The TCP contact force of ``arm`` after the last control tick (N): the simulator's
        own, without the latency and noise of :meth:`get_state` (for force stops and peaks)."""
        w = self._arm(arm).wrench
        return math.sqrt(float(w[:3] @ w[:3]))

    def joint_positions(self, arm: str) -> Array:
        """(7,) measured joint positions (rad)."""
        return self.data.qpos[self._arm(arm).ik.qpos_adr].copy()

    def joint_state(self, arm: str) -> tuple[tuple[str, ...], Array]:
        """Names (``<arm>/joint1..7``, ``<arm>/finger_a|b``) and positions of the MuJoCo joints."""
        a = self._arm(arm)
        adr = np.concatenate([a.ik.qpos_adr, a.finger_qpos])
        joint_ids = np.searchsorted(self.model.jnt_qposadr, adr)  # hinge/slide: one qpos each
        names = tuple(self.model.joint(int(j)).name for j in joint_ids)
        return names, self._measurement(a).joints.copy()

    def twin_scene(self) -> TwinScene:
        """The scene's visible geoms and task sites; from now on every tick samples the
        moving bodies for :meth:`twin_poses`."""
        with self.lock:
            if self._twin is None:
                self._twin = TwinSampler(self.model, self.data, self.arm_names)
                self._twin_poses = self._twin.sample(self.data, self.time_ns)
            return self._twin.scene

    def twin_poses(self) -> TwinPoses:
        if self._twin is None:
            self.twin_scene()
        poses = self._twin_poses
        if self.running and poses is not None:
            return poses
        with self.lock:
            assert self._twin is not None
            return self._twin.sample(self.data, self.time_ns)

    def joint_velocities(self, arm: str) -> Array:
        """(7,) measured joint velocities (rad/s)."""
        return self.data.qvel[self._arm(arm).ik.dof_adr].copy()

    def _measured_tcp(self, a: _Arm) -> Transform:
        d = self.data
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[a.tcp_site])
        return Transform(position=d.site_xpos[a.tcp_site].copy(), quat_wxyz=quat)

    def _measure(self, a: _Arm) -> _Measured:
        """Read one arm's sensors from ``data`` (hold ``lock``)."""
        d = self.data
        return _Measured(
            time_ns=self.time_ns,
            T_world_tcp=self._measured_tcp(a),
            gripper_width_m=float(np.sum(d.qpos[a.finger_qpos])),
            gripper_force_n=float(abs(d.actuator_force[a.grip_act])),
            wrench_tcp=a.wrench.copy(),
            joints=d.qpos[np.concatenate([a.ik.qpos_adr, a.finger_qpos])].copy(),
        )

    def _request_hold(self, a: _Arm) -> None:
        """Drop the target now (hold ``_cmd_lock``); the next tick latches the joints."""
        a.target = None
        a.holding = True
        a.hold_pending = True

    def _hold(self, a: _Arm) -> None:
        """Hold at once (hold ``lock``; no tick may run concurrently)."""
        with self._cmd_lock:
            a.target = None
            a.holding = True
            a.hold_pending = False
        self._latch_joints(a)

    def _latch_joints(self, a: _Arm) -> None:
        d = self.data
        a.q_cmd = d.qpos[a.ik.qpos_adr].copy()
        a.sp_pos, a.sp_rot = a.ik.fk(a.q_cmd)
        a.sp_vel = np.zeros(3)

    def _model_set_force_limit(self, a: _Arm, force_n: float) -> None:
        self.model.actuator_forcerange[a.grip_act] = (-force_n, force_n)

    def _advance_setpoint(self, a: _Arm, target: Transform, target_rot: Array) -> None:
        # First-order smoothing (targets arrive at 10-60 Hz; the setpoint moves every tick),
        # then the Cartesian speed limits.
        dt = self.control_dt_s
        lim = self.limits
        alpha = min(1.0, dt / self.target_smoothing_s) if self.target_smoothing_s > 0 else 1.0
        d = target.position - a.sp_pos
        dist = _norm(d)
        # speed: smoothing, the speed cap, and braking in time (v <= sqrt(2 a d))
        speed = min(alpha * dist / dt, lim.max_speed_m_s, np.sqrt(2.0 * lim.max_accel_m_s2 * dist))
        v_des = d * (speed / dist) if dist > 1e-12 else np.zeros(3)
        dv = v_des - a.sp_vel
        dv_n = _norm(dv)
        if dv_n > lim.max_accel_m_s2 * dt:
            dv *= lim.max_accel_m_s2 * dt / dv_n
        a.sp_vel = a.sp_vel + dv
        step = a.sp_vel * dt
        if _norm(step) >= dist:  # never overshoot the target
            a.sp_pos, a.sp_vel = target.position.copy(), np.zeros(3)
        else:
            a.sp_pos = a.sp_pos + step
        R_t = target_rot
        rv = alpha * rotation_error(R_t, a.sp_rot)
        ang = _norm(rv)
        if ang < 1e-12:
            return
        step_rad = min(ang, self.limits.max_angular_speed_rad_s * dt)
        axis = rv / ang
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        a.sp_rot = (np.eye(3) + np.sin(step_rad) * K + (1 - np.cos(step_rad)) * (K @ K)) @ a.sp_rot

    def _tick(self) -> None:
        m, d = self.model, self.data
        dt = self.control_dt_s
        with self._cmd_lock:  # this tick's commands, taken in one go
            commands = [(a, a.target, a.target_rot, a.grip_width_cmd, a.hold_pending)
                        for a in self._arms.values()]
            for a in self._arms.values():
                a.hold_pending = False
        for a, target, target_rot, grip_width_cmd, hold_pending in commands:
            if hold_pending:
                self._latch_joints(a)
            step = GRIPPER_SPEED_M_S * dt
            if target is None:  # holding: the joint targets stay where they are
                d.ctrl[a.joint_act] = a.q_cmd
                a.grip_ctrl += float(np.clip(grip_width_cmd - a.grip_ctrl, -step, step))
                d.ctrl[a.grip_act] = a.grip_ctrl
                continue
            self._advance_setpoint(a, target, target_rot)
            q_meas = d.qpos[a.ik.qpos_adr]
            q_new = a.ik.step(
                a.q_cmd,
                a.sp_pos,
                a.sp_rot,
                dq_max=_panda.QD_MAX * 0.9 * dt,
                max_tcp_step_m=self.limits.max_speed_m_s * dt,
            )
            q_new = np.clip(q_new, q_meas - MAX_JOINT_LAG_RAD, q_meas + MAX_JOINT_LAG_RAD)
            # velocity feed-forward through the position servo: kp (q* - q) + kv (qd* - qd)
            qd_ff = (q_new - a.q_cmd) / dt
            a.q_cmd = q_new
            d.ctrl[a.joint_act] = q_new + self._kv_over_kp * qd_ff
            a.grip_ctrl += float(np.clip(grip_width_cmd - a.grip_ctrl, -step, step))
            d.ctrl[a.grip_act] = a.grip_ctrl
        qpos, qvel, t = d.qpos.copy(), d.qvel.copy(), d.time
        bad_before = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        mujoco.mj_step(m, d, self.substeps)
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number != bad_before or not math.isfinite(
            float(d.qpos.sum() + d.qvel.sum())
        ):
            self._recover(qpos, qvel, t)
        for a in self._arms.values():
            a.payload = held_bodies(m, d, a.finger_a, a.finger_b, a.arm_bodies)
            pos = d.site_xpos[a.tcp_site]
            R = d.site_xmat[a.tcp_site].reshape(3, 3)
            a.wrench = contact_wrench(m, d, a.ee_bodies | a.payload, a.arm_bodies, pos, R)
            a.measured = self._measure(a)
        if self._twin is not None:
            self._twin_poses = self._twin.sample(d, self.time_ns)
        for cb in self._callbacks:
            cb(self)

    def _recover(self, qpos: Array, qvel: Array, t: float) -> None:
        """Physics diverged: restore the last good state, zero velocities, hold every arm."""
        self._bad_steps += 1
        log.error("simulation became unstable; restored the last good state and holding")
        d = self.data
        d.qpos[:] = qpos
        d.qvel[:] = 0.0
        d.time = t + self.control_dt_s
        mujoco.mj_forward(self.model, d)
        for a in self._arms.values():
            self._hold(a)

    @property
    def unstable_steps(self) -> int:
        """How many control ticks had to be restored after a physics divergence."""
        return self._bad_steps
