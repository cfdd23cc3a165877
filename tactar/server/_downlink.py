"""What goes down to the clients: the welcome, the state stream, arrows, cameras, events.

The state tick runs on the control thread (60 Hz): deadman, sensor staleness, the
``state`` message, and the snapshot the REST view reads. Arrow and camera frames are
packed on their feeds' threads; everything is handed to the event loop, where each
client's slots keep only the newest message of each stream.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tactar.robot import ArmState, TwinPoses
from tactar.server import _messages as m
from tactar.server._hub import Client
from tactar.server._rig import ArrowSample
from tactar.tactile import ArrowField, MountSpec
from tactar.teleop import ArmStatus

if TYPE_CHECKING:
    from tactar.server._core import ServerCore
    from tactar.server._policy import PlanView

log = logging.getLogger("tactar.server")


@dataclass
class SensorStatus:
    name: str
    arm: str
    kind: str
    rate_hz: float
    marker_count: int
    frame_time_ns: int | None = None
    """Capture time of the latest frame (the source's clock: simulated time in the sim)."""
    received_ns: int | None = None
    """When the server got it (monotonic clock; staleness is judged on this)."""
    frames: int = 0
    stale: bool = False


@dataclass(frozen=True)
class ArmSnapshot:
    state: ArmState
    status: ArmStatus
    joints: tuple[tuple[str, ...], np.ndarray] | None


@dataclass(frozen=True)
class Snapshot:
    """What the newest state tick saw (the REST view reads it from any thread)."""

    t_ns: int
    arms: dict[str, ArmSnapshot]
    recording: m.RecordingStatus
    controller_id: int | None


TWIN_STILL_M = 1e-5
"""Bodies that moved less than this (m, and as much in quaternion components) since the
last twin frame are still: no frame is sent for them."""


def _same_twin(poses: TwinPoses, sent: TwinPoses | None) -> bool:
    if sent is None or poses.position.shape != sent.position.shape:
        return False
    return (bool(np.array_equal(poses.visible, sent.visible))
            and float(np.max(np.abs(poses.position - sent.position), initial=0.0)) < TWIN_STILL_M
            and float(np.max(np.abs(poses.quat_wxyz - sent.quat_wxyz), initial=0.0))
            < TWIN_STILL_M)


class Downlink:
    """The downlink streams of one server."""

    def __init__(self, core: ServerCore) -> None:
        self._core = core
        self.sensors: dict[str, SensorStatus] = {
            f.name: SensorStatus(f.name, f.arm, f.kind, f.rate_hz, f.marker_count)
            for f in core.rig.feeds
        }
        self.snapshot: Snapshot | None = None
        self.started_ns = time.monotonic_ns()
        # finger-mounted pads: their arrows ride on the finger, wherever the gripper opened
        self._fingers: dict[str, tuple[str, MountSpec]] = {
            f.name: (f.arm, f.profile.mount) for f in core.rig.feeds
            if f.profile is not None and f.profile.mount.finger_axis is not None
        }
        twin = core.robot.twin_scene()
        self.scene: m.SceneMsg | None = m.scene_to_wire(twin) if twin is not None else None
        self.scene_json = m.to_json(self.scene) if self.scene is not None else None
        self._twin_index = 0
        self._twin_sent: TwinPoses | None = None
        self.last_twin: bytes | None = None
        """The newest twin frame sent (a new client gets it right after the scene)."""

    # ------------------------------------------------------------- any thread

    def event(self, name: str, detail: dict[str, object]) -> None:
        payload = m.to_json(m.Event(name=name, detail=detail))  # type: ignore[arg-type]
        self._core.to_loop(self._core.hub.broadcast_reply, payload)

    def arrow_publisher(self, name: str) -> Callable[[ArrowSample], None]:
        return lambda sample: self.publish_arrows(name, sample)

    def camera_publisher(self, name: str) -> Callable[[int, int, bytes], None]:
        def publish(time_ns: int, index: int, jpeg: bytes) -> None:
            data = m.pack_jpeg(name, jpeg, t_capture_ns=time_ns,
                               t_send_ns=time.monotonic_ns(), index=index)
            self._core.to_loop(self._core.hub.broadcast, f"cam/{name}", data, True)

        return publish

    def _on_finger(self, name: str, field: ArrowField) -> ArrowField:
        """A finger pad's arrows moved from its nominal mount to where the newest state tick
        saw its finger (the twin draws the finger there)."""
        arm, mount = self._fingers[name]
        snap = self.snapshot
        arm_snap = snap.arms.get(arm) if snap is not None else None
        if arm_snap is None:
            return field
        offset = mount.finger_offset_m(arm_snap.state.gripper_width_m)
        if offset is None or not np.all(np.isfinite(offset)):
            return field
        off = offset.astype(np.float32)
        return ArrowField(start_tcp=field.start_tcp + off, end_tcp=field.end_tcp + off,
                          heat=field.heat)

    def publish_plan(self, plan: PlanView, rate_hz: float) -> None:
        """The slow policy's newest chunk for one arm, mapped into the page's frame (any
        thread; a slow client gets the newest plan only)."""
        core = self._core
        T = core.calibration.T_xr_world
        points = T.apply(np.asarray(plan.positions_world, np.float64))
        msg = m.PlanMsg(arm=plan.arm, index=plan.index,
                        points_xr=[(float(x), float(y), float(z)) for x, y, z in points],
                        skipped=plan.skipped,
                        age_ms=max(0.0, (time.monotonic_ns() - plan.t_ns) * 1e-6),
                        rate_hz=rate_hz)
        core.to_loop(core.hub.broadcast, f"plan/{plan.arm}", m.to_json(msg))

    def publish_arrows(self, name: str, sample: ArrowSample) -> None:
        """Pack one arrow frame and hand it to the loop (any thread)."""
        field = self._on_finger(name, sample.field) if name in self._fingers else sample.field
        data = m.pack_arrows(name, field, t_capture_ns=sample.time_ns,
                             t_send_ns=time.monotonic_ns(), index=sample.index)
        self._core.to_loop(self._core.hub.broadcast, f"arrows/{name}", data)
        st = self.sensors.get(name)
        if st is not None:
            st.frame_time_ns = sample.time_ns
            st.received_ns = time.monotonic_ns()
            st.frames += 1
            st.marker_count = sample.marker_count or st.marker_count

    # ----------------------------------------------------------------- welcome

    def welcome(self, client: Client, reason: str) -> m.Welcome:
        info = self.rig_info()
        return m.Welcome(client_id=client.id, role=client.role, reason=reason,
                         arms=info.arms, sensors=info.sensors, cameras=info.cameras,
                         state_hz=info.state_hz, T_xr_world=info.T_xr_world,
                         simulated=info.simulated, twin=info.twin)

    def rig_info(self) -> m.RigInfo:
        core = self._core
        arms = [
            m.ArmInfo(
                name=a,
                hand=core.teleop.hand_of(a),
                mode=core.settings.teleop.for_arm(a).mode.value,
                gripper_max_width_m=core.settings.teleop.for_arm(a).gripper_max_width_m,
            )
            for a in core.robot.arm_names
        ]
        sensors = [
            m.SensorInfo(name=s.name, arm=s.arm, kind=s.kind, rate_hz=s.rate_hz,  # type: ignore[arg-type]
                         marker_count=s.marker_count)
            for s in self.sensors.values()
        ]
        cams = [m.CameraInfo(name=c.name, rate_hz=c.rate_hz, jpeg_quality=c.jpeg_quality)
                for c in core.rig.cameras]
        return m.RigInfo(arms=arms, sensors=sensors, cameras=cams,
                         state_hz=core.settings.streams.state_hz,
                         T_xr_world=m.pose_to_wire(core.calibration.T_xr_world),
                         simulated=core.rig.simulated, twin=self.scene is not None)

    # ------------------------------------------------------------ state tick

    def tick(self, now_ns: int) -> None:
        """Deadman, sensor staleness and the state stream (control thread)."""
        core = self._core
        core.after_stall_if_any()
        if core.teleop.check_deadman(now_ns, last_uplink_ns=core.arbiter.last_uplink_ns()):
            log.warning("deadman fired: arms hold, clutch released")
        self._check_stale(now_ns)
        arms: dict[str, m.ArmStateMsg] = {}
        snapshot_arms: dict[str, ArmSnapshot] = {}
        for arm in core.robot.arm_names:
            st = core.robot.get_state(arm)
            status = core.teleop.status(arm)
            snapshot_arms[arm] = ArmSnapshot(st, dataclasses.replace(status),
                                             core.robot.joint_state(arm))
            arms[arm] = m.ArmStateMsg(
                T_xr_tcp=m.pose_to_wire(core.calibration.tcp_in_xr(st.T_world_tcp)),
                gripper_width_m=float(st.gripper_width_m),
                gripper_force_n=float(st.gripper_force_n),
                engaged=status.engaged,
                holding=bool(st.holding),
                fault=status.fault,
                tcp_force_n=st.tcp_force_n,
                driver=core.driver(arm),
            )
            for feed in core.rig.feeds:
                if feed.arm == arm:
                    feed.observe_gripper(float(st.gripper_width_m), float(st.gripper_force_n))
                    feed.observe_state(st)
        echo = None
        controller_id = core.arbiter.controller_id
        if core.uplink.echo is not None and controller_id is not None:
            seq, t_client_ms, recv_ns = core.uplink.echo
            echo = m.Echo(seq=seq, t_client_ms=t_client_ms, held_ms=(now_ns - recv_ns) * 1e-6)
        recording = core.recording_status()
        msg = m.StateMsg(t_server_ns=now_ns, arms=arms, recording=recording,
                         controller_id=controller_id, echo=echo)
        self.snapshot = Snapshot(now_ns, snapshot_arms, recording, controller_id)
        core.to_loop(core.hub.broadcast, "state", m.to_json(msg))
        if self.scene is not None:
            self._publish_twin()

    def _publish_twin(self) -> None:
        """The moving bodies' poses, a frame per state tick, in the bulk slot: a client's
        arrows and state go out first, and a slow client drops twin frames, never queues."""
        core = self._core
        poses = core.robot.twin_poses()
        if poses is None or _same_twin(poses, self._twin_sent):
            return  # nothing moved by more than the page could show
        data = m.pack_twin(poses, t_send_ns=time.monotonic_ns(), index=self._twin_index)
        self._twin_index += 1
        self._twin_sent = poses
        self.last_twin = data
        core.to_loop(core.hub.broadcast, m.TWIN_STREAM, data, True)  # after arrows and state

    def _check_stale(self, now_ns: int) -> None:
        limit_ns = int(self._core.settings.streams.sensor_stale_s * 1e9)
        for st in self.sensors.values():
            if st.kind == "force":
                continue
            last = st.received_ns if st.received_ns is not None else self.started_ns
            stale = now_ns - last > limit_ns
            if stale != st.stale:
                st.stale = stale
                self.event("sensor_stale" if stale else "sensor_ok", {"sensor": st.name})
