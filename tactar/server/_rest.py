"""The REST view (``GET /api/state``, ``/api/health``) as typed models, documented in the
OpenAPI schema at ``/api/docs``.

Arms share :class:`tactar.server.protocol.ArmFlags` with the ``state`` message; poses here
are in the robot world frame with ``[w, x, y, z]`` quaternions (the Python convention),
where the WebSocket sends local-floor poses in ``[x, y, z, w]``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from tactar.geometry import Transform
from tactar.server import _messages as m

if TYPE_CHECKING:
    from tactar.server._core import ServerCore


class _View(BaseModel):
    model_config = ConfigDict(frozen=True)


class RobotPose(_View):
    """A pose in the robot world frame (z-up): position (m), rotation ``[w, x, y, z]``."""

    position: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]

    @classmethod
    def of(cls, T: Transform) -> RobotPose:
        return cls(position=tuple(T.position.tolist()),
                   quaternion_wxyz=tuple(T.quat_wxyz.tolist()))


class JointsView(_View):
    names: list[str]
    position: list[float] = Field(description="rad for the arm joints, m for the fingers")


class ArmView(m.ArmFlags):
    tcp: RobotPose = Field(description="measured TCP pose, robot world frame")
    time_ns: int = Field(description="the robot's clock (simulated time in the simulator)")
    joints: JointsView | None = Field(
        default=None, description="joint positions, when the robot exposes them (the "
        "simulator does; the preview poses the robot bodies with them)")


class SensorView(_View):
    arm: str
    kind: Literal["optical", "force"]
    frame_time_ns: int | None = Field(description="capture time of the newest frame")
    marker_count: int
    frames: int
    stale: bool


class ClientView(_View):
    id: int
    role: Literal["control", "watch"]
    client: str = Field(description="what the client said it is in hello")
    sent: int
    dropped: int = Field(description="stream messages replaced before they were sent")
    uplink_dropped: int = Field(description="its messages dropped: its queue was full")
    uplink_throttled_s: float = Field(description="time it was made to wait for its budget")
    pending: int
    errors: dict[str, int]


class Percentiles(_View):
    n: int
    p50: float | None = None
    p99: float | None = None
    max: float | None = None

    @classmethod
    def of_ns(cls, samples_ns: list[int]) -> Percentiles:
        if not samples_ns:
            return cls(n=0)
        a = np.asarray(samples_ns, dtype=np.float64) * 1e-6
        p50, p99 = np.percentile(a, [50, 99])
        return cls(n=int(a.size), p50=round(float(p50), 3), p99=round(float(p99), 3),
                   max=round(float(a.max()), 3))


class ControlView(_View):
    alive: bool
    state_age_s: float | None = Field(description="age of the newest state tick")
    stalls: int
    longest_stall_s: float
    tick_errors: int
    loop_errors: int
    jobs: int
    ticks: int
    frame_lag_ms: Percentiles = Field(
        description="controller frame arrived -> its commands sent, newest 4096 frames")


class CalibrationView(_View):
    T_xr_world: RobotPose = Field(description="pose of the robot world frame in local-floor")
    default: bool


class ApiState(_View):
    """``GET /api/state``: everything an operator or a script needs to see."""

    arms: dict[str, ArmView]
    fault: str = Field(description="why the watchdog holds the arms (a stalled control "
                       "loop), or empty")
    control: ControlView
    sensors: dict[str, SensorView]
    recording: m.RecordingStatus
    controller_id: int | None
    clients: list[ClientView]
    errors: dict[str, int] = Field(description="errors by code since the start")
    uplink_overflow: int
    calibration: CalibrationView


class Health(_View):
    status: Literal["ok", "not ready"]
    reason: str = ""
    schema_: int = Field(default=m.SCHEMA_VERSION, alias="schema")

    model_config = ConfigDict(frozen=True, populate_by_name=True)


def api_state(core: ServerCore) -> ApiState:
    """The REST view from the newest state tick (any thread; never waits for the control
    thread, so it answers, with ``fault``, even in a stall)."""
    import time

    snap = core.downlink.snapshot
    arms: dict[str, ArmView] = {}
    if snap is not None:
        for arm, a in snap.arms.items():
            st = a.state
            joints = None
            if a.joints is not None:
                joints = JointsView(names=list(a.joints[0]), position=a.joints[1].tolist())
            arms[arm] = ArmView(
                tcp=RobotPose.of(st.T_world_tcp), time_ns=int(st.time_ns),
                gripper_width_m=float(st.gripper_width_m),
                gripper_force_n=float(st.gripper_force_n), engaged=a.status.engaged,
                holding=bool(st.holding), fault=a.status.fault, joints=joints,
                tcp_force_n=st.tcp_force_n, driver=core.driver(arm))
    control = core.control
    fault = ""
    if control.stalled:
        fault = f"control loop stalled for {control.stalled_s:.2f} s: arms held"
    elif not control.alive:
        fault = "control loop stopped"
    return ApiState(
        arms=arms,
        fault=fault,
        control=ControlView(
            alive=control.alive,
            state_age_s=None if snap is None else (time.monotonic_ns() - snap.t_ns) * 1e-9,
            stalls=control.stats.stalls,
            longest_stall_s=round(control.stats.longest_stall_s, 3),
            tick_errors=control.stats.tick_errors,
            loop_errors=control.stats.loop_errors,
            jobs=control.stats.jobs,
            ticks=control.stats.ticks,
            frame_lag_ms=Percentiles.of_ns(list(core.frame_lag_ns)),
        ),
        sensors={
            s.name: SensorView(arm=s.arm, kind=s.kind, frame_time_ns=s.frame_time_ns,  # type: ignore[arg-type]
                               marker_count=s.marker_count, frames=s.frames, stale=s.stale)
            for s in list(core.downlink.sensors.values())
        },
        recording=snap.recording if snap is not None else core.recording_status(),
        # the tick's, as the arms are: never "no controller" with an arm still engaged
        controller_id=snap.controller_id if snap is not None else core.arbiter.controller_id,
        clients=[
            ClientView(id=c.id, role=c.role, client=c.label, sent=c.stats.sent,
                       dropped=c.stats.dropped, uplink_dropped=c.stats.uplink_dropped,
                       uplink_throttled_s=round(c.uplink.throttled_s, 3), pending=c.pending,
                       errors=dict(c.stats.errors))
            for c in list(core.hub.clients.values())
        ],
        errors=dict(core.errors),
        uplink_overflow=control.stats.dropped,
        calibration=CalibrationView(T_xr_world=RobotPose.of(core.calibration.T_xr_world),
                                    default=core.calibration.is_default),
    )


def health(core: ServerCore) -> Health:
    reason = ""
    if not core.ready:
        reason = "starting or stopping"
    elif not core.control.alive:
        reason = "control loop stopped"
    elif core.control.stalled:
        reason = f"control loop stalled for {core.control.stalled_s:.2f} s (arms held)"
    return Health(status="not ready" if reason else "ok", reason=reason)
