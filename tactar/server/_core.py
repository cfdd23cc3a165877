"""The server's state machine: who controls, what each uplink does, what goes down.

Threads: the event loop only moves bytes (``open_client``, ``receive_*``,
``close_client`` and the hub). Everything that decides or touches the robot runs on the
control thread (:mod:`tactar.server._control`): message handling, control hand-over, the
teleoperator, the deadman and the state tick. Sensor and camera threads pack their binary
frames themselves. Whatever goes to a client is handed to the loop with
``loop.call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import dataclasses
import functools
import logging
import secrets
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from tactar.geometry import vector_norm
from tactar.robot import ArmState
from tactar.server import _messages as m
from tactar.server._control import ControlThread
from tactar.server._hub import Client, Hub
from tactar.server._rig import ArrowSample, Rig
from tactar.server._settings import ServeSettings
from tactar.tactile import ArrowField
from tactar.teleop import (
    Action,
    ArmStatus,
    HandSample,
    Teleoperator,
    XRCalibration,
    check_calibration,
    default_calibration,
    delete_calibration,
    load_calibration,
    save_calibration,
)

log = logging.getLogger("tactar.server")

_INVALID_TYPES = {
    "value_error", "finite_number", "greater_than_equal", "less_than_equal", "greater_than",
    "less_than",
}


@dataclass(frozen=True)
class _ArmSnapshot:
    state: ArmState
    status: ArmStatus
    joints: tuple[tuple[str, ...], np.ndarray] | None


@dataclass(frozen=True)
class _Snapshot:
    """What the newest state tick saw (the REST view reads it from any thread)."""

    t_ns: int
    arms: dict[str, _ArmSnapshot]
    recording: m.RecordingStatus
    controller_id: int | None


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


def classify_validation_error(exc: ValidationError) -> tuple[m.ErrorCode, str]:
    """An error code and a one-line message for a message that failed validation."""
    errors = exc.errors(include_url=False)
    first = errors[0]
    kind = first["type"]
    where = ".".join(str(x) for x in first["loc"])
    if kind == "json_invalid":
        return "malformed", f"not valid JSON: {first['msg']}"
    if kind == "union_tag_invalid":
        return "unknown_type", f"unknown message type; known: {', '.join(m.UPLINK_TYPES)}"
    if kind in ("union_tag_not_found", "model_attributes_type", "model_type"):
        return "malformed", "a message must be a JSON object with a 'type' field"
    for e in errors:
        if e["type"] in _INVALID_TYPES or (e["type"] == "float_type" and e["input"] is None):
            loc = ".".join(str(x) for x in e["loc"])
            return "invalid_value", f"{loc}: {e['msg']} (NaN or out of range)"
    return "malformed", f"{where}: {first['msg']}"


def _percentiles_ms(samples_ns: list[int]) -> dict[str, float | int]:
    if not samples_ns:
        return {"n": 0}
    a = np.asarray(samples_ns, dtype=np.float64) * 1e-6
    p50, p99 = np.percentile(a, [50, 99])
    return {"n": int(a.size), "p50": round(float(p50), 3), "p99": round(float(p99), 3),
            "max": round(float(a.max()), 3)}


class ServerCore:
    """Connections, control, teleoperation and the downlink streams of one server."""

    def __init__(self, settings: ServeSettings, rig: Rig, *, token: str) -> None:
        self.settings = settings
        self.rig = rig
        self.robot = rig.robot
        self.token = token
        self.hub = Hub()
        self.controller_id: int | None = None
        self.errors: Counter[str] = Counter()
        self.calibration: XRCalibration = load_calibration(
            settings.calibration_dir, xr_origin_in_world_m=settings.teleop.xr_origin_in_world_m
        )
        self.teleop = Teleoperator(self.robot, settings.teleop, on_action=self._on_action)
        self.sensors: dict[str, SensorStatus] = {}
        for feed in rig.feeds:
            self.sensors[feed.name] = SensorStatus(
                feed.name, feed.arm, feed.kind, feed.rate_hz, feed.marker_count
            )
        if rig.wrench_profile is not None:
            for arm in self.robot.arm_names:
                self.sensors[f"{arm}/wrench"] = SensorStatus(
                    f"{arm}/wrench", arm, "force", settings.streams.state_hz, 0
                )
        self.ready = False
        self.loop: asyncio.AbstractEventLoop | None = None
        self._echo: tuple[int, float, int] | None = None  # seq, t_client_ms, received ns
        self._wrench_index = 0
        self._started_ns = time.monotonic_ns()
        self._clients: dict[int, Client] = {}  # control thread's view of the connections
        self._stall_s = 0.0  # set by the watchdog: the clutch is released on the next beat
        self.frame_lag_ns: collections.deque[int] = collections.deque(maxlen=4096)
        """Controller frame arrived -> its commands sent to the robot, newest frames."""
        self._snapshot: _Snapshot | None = None
        self.control = ControlThread(
            self.tick,
            period_s=1.0 / settings.streams.state_hz,
            lane_limit=settings.streams.uplink_queue,
            priority_lane=lambda: self.controller_id,
            on_error=self._on_control_error,
            stall_s=settings.streams.control_stall_s,
            on_stall=self._on_stall,
        )
        self._closed = False
        self._close_lock = threading.Lock()
        # starting / finalising an episode file can take a while: never on the control thread
        self._recorder_worker = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="tactar-episode"
        )

    # ------------------------------------------------------------------ lifetime

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self._started_ns = time.monotonic_ns()
        await asyncio.to_thread(self.rig.open)
        await asyncio.to_thread(self._start_feeds)  # worker processes take a moment
        self.control.start()
        self.ready = True

    def _start_feeds(self) -> None:
        for feed in self.rig.feeds:
            feed.start(self._make_arrow_publisher(feed.name))
        for cam in self.rig.cameras:
            cam.start(self._make_camera_publisher(cam.name))

    async def stop(self) -> None:
        self.ready = False
        with contextlib.suppress(Exception):
            await asyncio.wait_for(
                asyncio.wrap_future(self.control.call(self.teleop.release_all, "server stopping")),
                timeout=5.0,
            )
        for client in list(self.hub.clients.values()):
            self.hub.remove(client)
        await asyncio.to_thread(self.close_sync)

    def close_sync(self) -> None:
        """Stop the threads and close the rig (arms hold first). Idempotent; also the
        safety net when the ASGI lifespan shutdown did not run."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self.ready = False
        self.control.stop()
        with contextlib.suppress(Exception):
            self.teleop.release_all("server stopping")
        self._recorder_worker.shutdown(wait=True)
        self.rig.close()

    # ---------------------------------------------------- event loop side (I/O)

    def open_client(self, client: Client) -> None:
        self.hub.add(client)
        self.control.submit(self._connect, client, lane=client.id, bounded=False)

    def receive_text(self, client: Client, text: str) -> None:
        received_ns = client.last_received_ns or time.monotonic_ns()
        if not self.control.submit(self.handle_text, client, text, received_ns, lane=client.id):
            client.stats.uplink_dropped += 1  # only this client's messages are lost

    def receive_bytes(self, client: Client, data: bytes) -> None:
        if not self.control.submit(self.handle_bytes, client, data, lane=client.id):
            client.stats.uplink_dropped += 1

    def close_client(self, client: Client) -> None:
        self.hub.remove(client)
        self.control.submit(self.disconnect, client, lane=client.id, bounded=False)

    async def _close_after_flush(self, client: Client, code: int) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 1.0
        while client.pending and loop.time() < deadline:
            await asyncio.sleep(0.01)
        with contextlib.suppress(Exception):
            await client.ws.close(code=code)

    def _to_loop(self, fn: Callable[..., object], *args: object) -> None:
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(functools.partial(fn, *args))

    # ------------------------------------------------------ control thread side

    def _on_control_error(self, exc: BaseException) -> None:
        """Control thread: a tick or the loop failed unexpectedly; hold and go on."""
        self.errors["control"] += 1
        self.teleop.release_all(f"server error: {type(exc).__name__}; press grip again")

    def _on_stall(self, stalled_s: float) -> None:
        """Watchdog thread: the control loop stopped beating. Hold every arm from here
        (the robot is thread-safe); the clutch is released when the loop beats again."""
        self._stall_s = stalled_s
        for arm in self.robot.arm_names:
            try:
                self.robot.hold(arm)
            except Exception as exc:
                log.error("watchdog could not hold arm %s: %s", arm, exc)

    def _after_stall(self) -> None:
        """Control thread: the first beat after a stall releases every clutch."""
        stalled_s, self._stall_s = self._stall_s, 0.0
        ms = round(max(stalled_s, self.control.stats.longest_stall_s) * 1000)
        self.teleop.release_all(f"control loop stalled for {ms} ms; press grip again")
        self.errors["control_stall"] += 1

    def token_ok(self, token: str | None) -> bool:
        return token is not None and secrets.compare_digest(token.encode(), self.token.encode())

    def _connect(self, client: Client) -> None:
        self._clients[client.id] = client

    def disconnect(self, client: Client) -> None:
        self._clients.pop(client.id, None)
        if self.controller_id == client.id:
            self.controller_id = None
            self.teleop.release_all("client gone")
            self._event("control", {"controller_id": None})

    def _error(self, client: Client, code: m.ErrorCode, message: str, seq: int | None = None,
               ) -> None:
        self.errors[code] += 1
        client.stats.errors[code] += 1
        now = time.monotonic()
        repeat_s = self.settings.streams.error_repeat_s
        if now - client.last_error_sent.get(code, -1e9) < repeat_s:
            return
        client.last_error_sent[code] = now
        self._reply(client, m.ErrorMsg(code=code, message=message, seq=seq))

    def _reply(self, client: Client, msg: m._Msg) -> None:
        self._to_loop(client.reply, m.to_json(msg))

    def _event(self, name: str, detail: dict[str, object]) -> None:
        payload = m.to_json(m.Event(name=name, detail=detail))  # type: ignore[arg-type]
        self._to_loop(self.hub.broadcast_reply, payload)

    # --------------------------------------------------------------- uplink

    def handle_text(self, client: Client, text: str, received_ns: int | None = None) -> None:
        """One text frame from ``client`` that arrived at ``received_ns``; never raises."""
        if received_ns is None:
            received_ns = time.monotonic_ns()
        if self._stall_s:
            self._after_stall()
        limit = self.settings.streams.max_message_bytes
        if len(text) > limit or len(text.encode("utf-8")) > limit:
            self._error(client, "too_large", f"message larger than {limit} bytes")
            return
        try:
            msg = m.uplink_adapter.validate_json(text)
        except ValidationError as exc:
            code, message = classify_validation_error(exc)
            self._error(client, code, message)
            if client.id == self.controller_id and exc.errors()[0]["loc"][:1] == ("xr_frame",):
                self.teleop.release_all(f"invalid frame: {message}")
            return
        try:
            self._dispatch(client, msg, received_ns)
        except Exception as exc:  # a bug must not take the server down
            log.exception("handling %s from client %d failed", msg.type, client.id)
            self.teleop.release_all("server error")
            self._error(client, "malformed", f"could not handle the message: {exc}")

    def handle_bytes(self, client: Client, data: bytes) -> None:
        self._error(client, "binary_unsupported",
                    f"binary uplink is not part of schema {m.SCHEMA_VERSION}; send JSON text")

    def _dispatch(self, client: Client, msg: object, received_ns: int) -> None:
        if isinstance(msg, m.Hello):
            self._hello(client, msg)
            return
        if not client.hello_ok:
            self._error(client, "hello_required", "send hello first")
            return
        if isinstance(msg, m.XRFrame):
            self._xr_frame(client, msg, received_ns)
        elif isinstance(msg, m.Ping):
            self._reply(client, m.Pong(t_client_ms=msg.t_client_ms,
                                       t_server_ns=time.monotonic_ns()))
        elif isinstance(msg, m.Command):
            self._command(client, msg)
        elif isinstance(msg, m.CalibrationMsg):
            self._calibration(client, msg)

    def _hello(self, client: Client, msg: m.Hello) -> None:
        if msg.schema_ != m.SCHEMA_VERSION:
            self._error(client, "schema_mismatch",
                        f"client speaks schema {msg.schema_}, server {m.SCHEMA_VERSION}; "
                        "reload the page")
            client.close_code = 4001
            self._to_loop(self._schedule_close, client, 4001)
            return
        client.label = msg.client
        client.hello_ok = True
        reason = ""
        if not msg.want_control:
            reason = "watching by request"
        elif not client.has_token:
            reason = "no valid token in the URL: watch only"
        elif self.controller_id is not None and self.controller_id != client.id:
            reason = f"client {self.controller_id} controls; send take_control to take over"
        else:
            self._set_controller(client)
        welcome = m.to_json(self.welcome(client, reason))

        def greet() -> None:  # on the loop: the welcome goes out before any stream
            client.reply(welcome)
            client.greeted = True

        self._to_loop(greet)

    def _set_controller(self, client: Client | None) -> None:
        old = self._clients.get(self.controller_id) if self.controller_id else None
        if old is not None and old is not client:
            old.role = "watch"
        if client is not None:
            client.role = "control"
            client.last_seq = None
        self.teleop.release_all("control handed over")
        self.controller_id = client.id if client is not None else None
        self._event("control", {"controller_id": self.controller_id})

    def _xr_frame(self, client: Client, msg: m.XRFrame, received_ns: int) -> None:
        if client.id != self.controller_id:
            self._error(client, "not_controller", "watchers cannot drive the robot", msg.seq)
            return
        if client.last_seq is not None and msg.seq <= client.last_seq:
            return  # stale or duplicated frame
        client.last_seq = msg.seq
        now = received_ns  # the deadman and the speed limit see arrival times
        try:
            hands = {name: self._hand_sample(h) for name, h in msg.hands.items()}
        except ValueError as exc:
            self._error(client, "invalid_value", f"bad controller pose: {exc}", msg.seq)
            self.teleop.release_all("invalid controller pose")
            return
        self._echo = (msg.seq, msg.t_client_ms, now)
        self.teleop.update(hands, now)
        self.frame_lag_ns.append(time.monotonic_ns() - received_ns)
        listener = self.rig.controller_listener
        if listener is not None:
            for name, sample in hands.items():
                if sample.tracked:
                    arm = next((a for a in self.robot.arm_names
                                if self.teleop.hand_of(a) == name), None)
                    engaged = arm is not None and self.teleop.status(arm).engaged
                    listener(name, sample, engaged)

    def _hand_sample(self, hand: m.Hand) -> HandSample:
        buttons = frozenset(k for k, v in hand.buttons.model_dump().items() if v)
        if not hand.tracked or hand.position is None or hand.quaternion_xyzw is None:
            return HandSample(False, None, hand.trigger, hand.grip, buttons)
        q = np.asarray(hand.quaternion_xyzw, dtype=np.float64)
        if vector_norm(q) < 1e-6:
            raise ValueError("zero quaternion")
        T = self.calibration.controller_in_world(hand.position, q)
        return HandSample(True, T, hand.trigger, hand.grip, buttons)

    def _command(self, client: Client, msg: m.Command) -> None:
        if msg.name == "take_control":
            if not client.has_token:
                self._error(client, "control_denied", "no valid token: watch only")
            elif self.controller_id == client.id:
                return
            elif self.controller_id is not None and self.teleop.any_engaged:
                self._error(client, "control_denied", "the controller's clutch is held")
            else:
                self._set_controller(client)
            return
        if client.id != self.controller_id:
            self._error(client, "not_controller", f"{msg.name} needs the controlling client")
            return
        if msg.name == "release_control":
            self._set_controller(None)
            client.role = "watch"
        elif msg.name == "reset_tactile":
            self._on_action("reset_tactile", msg.arm)
        elif msg.name == "start_episode":
            self._recorder("start_episode")
        elif msg.name == "stop_episode":
            self._recorder("stop_episode")
        elif msg.name == "discard_episode":
            self._recorder("discard_episode")

    def _calibration(self, client: Client, msg: m.CalibrationMsg) -> None:
        if client.id != self.controller_id:
            self._error(client, "not_controller", "only the controlling client calibrates")
            return
        if self.teleop.any_engaged:
            self.teleop.release_all("calibration changed")
        if msg.action == "reset":
            delete_calibration(self.settings.calibration_dir)
            self.calibration = default_calibration(self.settings.teleop.xr_origin_in_world_m)
        else:
            if msg.T_xr_world is None:
                self._error(client, "malformed", "calibration set needs T_xr_world")
                return
            try:
                check_calibration(msg.T_xr_world.position, msg.T_xr_world.quaternion_xyzw)
                calibration = XRCalibration(m.pose_from_wire(msg.T_xr_world), is_default=False)
            except ValueError as exc:
                self._error(client, "invalid_value", f"T_xr_world: {exc}")
                return
            self.calibration = calibration
            save_calibration(self.settings.calibration_dir, self.calibration)
        self._event("calibration", {"T_xr_world": m.pose_to_wire(
            self.calibration.T_xr_world).model_dump()})

    # ------------------------------------------------------------- actions

    def _on_action(self, action: Action, arm: str | None) -> None:
        if action == "toggle_episode":
            recording = self.rig.recorder.status().get("state") == "recording"
            self._recorder("stop_episode" if recording else "start_episode")
        elif action == "discard_episode":
            self._recorder("discard_episode")
        elif action == "reset_tactile":
            names = [f.name for f in self.rig.feeds if arm is None or f.arm == arm]
            for feed in self.rig.feeds:
                if feed.name in names:
                    feed.reset_reference()
            self._event("tactile_reset", {"sensors": names})

    def _recorder(self, what: str) -> None:
        """Start / stop / discard an episode on the episode worker, then tell everyone."""

        def run() -> None:
            try:
                getattr(self.rig.recorder, what)()
            except Exception as exc:
                log.error("recorder %s failed: %s", what, exc)
            self._event("recording", self.recording_status().model_dump())

        with contextlib.suppress(RuntimeError):  # shutting down
            self._recorder_worker.submit(run)

    def recording_status(self) -> m.RecordingStatus:
        try:
            return m.RecordingStatus.model_validate(self.rig.recorder.status())
        except Exception as exc:
            log.warning("recorder status unreadable: %s", exc)
            return m.RecordingStatus()

    # ------------------------------------------------------------- downlink

    def welcome(self, client: Client, reason: str) -> m.Welcome:
        return m.Welcome(
            client_id=client.id,
            role=client.role,
            reason=reason,
            **self.rig_info(),
        )

    def rig_info(self) -> dict[str, object]:
        arms = [
            m.ArmInfo(
                name=a,
                hand=self.teleop.hand_of(a),
                mode=self.settings.teleop.for_arm(a).mode.value,
                gripper_max_width_m=self.settings.teleop.for_arm(a).gripper_max_width_m,
            )
            for a in self.robot.arm_names
        ]
        sensors = [
            m.SensorInfo(name=s.name, arm=s.arm, kind=s.kind, rate_hz=s.rate_hz,  # type: ignore[arg-type]
                         marker_count=s.marker_count)
            for s in self.sensors.values()
        ]
        cams = [
            m.CameraInfo(name=c.name, rate_hz=c.rate_hz, jpeg_quality=c.jpeg_quality)
            for c in self.rig.cameras
        ]
        return {
            "arms": arms,
            "sensors": sensors,
            "cameras": cams,
            "state_hz": self.settings.streams.state_hz,
            "T_xr_world": m.pose_to_wire(self.calibration.T_xr_world),
        }

    def _schedule_close(self, client: Client, code: int) -> None:
        asyncio.get_running_loop().create_task(self._close_after_flush(client, code))

    def _make_arrow_publisher(self, name: str) -> Callable[[ArrowSample], None]:
        return lambda sample: self.publish_arrows(name, sample)

    def _make_camera_publisher(self, name: str) -> Callable[[int, int, bytes], None]:
        def publish(time_ns: int, index: int, jpeg: bytes) -> None:
            data = m.pack_jpeg(name, jpeg, t_capture_ns=time_ns,
                               t_send_ns=time.monotonic_ns(), index=index)
            self._to_loop(self.hub.broadcast, f"cam/{name}", data, True)

        return publish

    def publish_arrows(self, name: str, sample: ArrowSample) -> None:
        """Pack one arrow frame and hand it to the loop (any thread)."""
        data = m.pack_arrows(name, sample.field, t_capture_ns=sample.time_ns,
                             t_send_ns=time.monotonic_ns(), index=sample.index)
        self._to_loop(self.hub.broadcast, f"arrows/{name}", data)
        st = self.sensors.get(name)
        if st is not None:
            st.frame_time_ns = sample.time_ns
            st.received_ns = time.monotonic_ns()
            st.frames += 1
            st.marker_count = sample.marker_count or st.marker_count

    def _last_uplink_ns(self) -> int | None:
        """When the controller's newest message arrived (stamped on the loop, so a message
        still waiting for the control thread counts: the deadman measures the link)."""
        client = self._clients.get(self.controller_id) if self.controller_id else None
        return None if client is None else client.last_received_ns

    def tick(self, now_ns: int) -> None:
        """Deadman, sensor staleness, the state and wrench streams."""
        if self._stall_s:
            self._after_stall()
        if self.teleop.check_deadman(now_ns, last_uplink_ns=self._last_uplink_ns()):
            log.warning("deadman fired: arms hold, clutch released")
        self._check_stale(now_ns)
        arms: dict[str, m.ArmStateMsg] = {}
        snapshot_arms: dict[str, _ArmSnapshot] = {}
        for arm in self.robot.arm_names:
            st = self.robot.get_state(arm)
            status = self.teleop.status(arm)
            snapshot_arms[arm] = _ArmSnapshot(st, dataclasses.replace(status),
                                              self.robot.joint_state(arm))
            arms[arm] = m.ArmStateMsg(
                T_xr_tcp=m.pose_to_wire(self.calibration.tcp_in_xr(st.T_world_tcp)),
                gripper_width_m=float(st.gripper_width_m),
                gripper_force_n=float(st.gripper_force_n),
                engaged=status.engaged,
                holding=bool(st.holding),
                fault=status.fault,
            )
            if self.rig.wrench_profile is not None:
                self._wrench(arm, st.wrench_tcp, now_ns)
            for feed in self.rig.feeds:
                if feed.arm == arm:
                    feed.observe_gripper(float(st.gripper_width_m), float(st.gripper_force_n))
        echo = None
        if self._echo is not None and self.controller_id is not None:
            seq, t_client_ms, recv_ns = self._echo
            echo = m.Echo(seq=seq, t_client_ms=t_client_ms, held_ms=(now_ns - recv_ns) * 1e-6)
        recording = self.recording_status()
        msg = m.StateMsg(t_server_ns=now_ns, arms=arms, recording=recording,
                         controller_id=self.controller_id, echo=echo)
        self._snapshot = _Snapshot(now_ns, snapshot_arms, recording, self.controller_id)
        self._to_loop(self.hub.broadcast, "state", m.to_json(msg))

    def _wrench(self, arm: str, wrench: np.ndarray, now_ns: int) -> None:
        from tactar.tactile.field import wrench_arrows

        assert self.rig.wrench_profile is not None
        name = f"{arm}/wrench"
        try:
            field: ArrowField = wrench_arrows(self.rig.wrench_profile, np.asarray(wrench))
        except ValueError:
            return
        self._wrench_index += 1
        st = self.sensors[name]
        st.frame_time_ns = st.received_ns = now_ns
        st.frames += 1
        data = m.pack_arrows(name, field, t_capture_ns=now_ns, t_send_ns=now_ns,
                             index=self._wrench_index)
        self._to_loop(self.hub.broadcast, f"arrows/{name}", data)

    def _check_stale(self, now_ns: int) -> None:
        limit_ns = int(self.settings.streams.sensor_stale_s * 1e9)
        for st in self.sensors.values():
            if st.kind == "force":
                continue
            last = st.received_ns if st.received_ns is not None else self._started_ns
            stale = now_ns - last > limit_ns
            if stale != st.stale:
                st.stale = stale
                self._event("sensor_stale" if stale else "sensor_ok", {"sensor": st.name})

    # ------------------------------------------------------------- REST view

    def api_state(self) -> dict[str, object]:
        """The REST view, from the newest state tick: any thread may call it and it never
        waits for the control thread (so it answers, with ``fault``, even in a stall)."""
        snap = self._snapshot
        now_ns = time.monotonic_ns()
        arms: dict[str, object] = {}
        if snap is not None:
            for arm, a in snap.arms.items():
                st = a.state
                entry: dict[str, object] = {
                    "tcp": st.T_world_tcp.to_dict(),
                    "time_ns": int(st.time_ns),
                    "gripper_width": float(st.gripper_width_m),
                    "gripper_force": float(st.gripper_force_n),
                    "engaged": a.status.engaged,
                    "holding": bool(st.holding),
                    "fault": a.status.fault,
                }
                if a.joints is not None:
                    entry["joints"] = {"names": list(a.joints[0]),
                                       "position": a.joints[1].tolist()}
                arms[arm] = entry
        control = self.control
        age_s = None if snap is None else (now_ns - snap.t_ns) * 1e-9
        fault = ""
        if control.stalled:
            fault = f"control loop stalled for {control.stalled_s:.2f} s: arms held"
        elif not control.alive:
            fault = "control loop stopped"
        return {
            "arms": arms,
            "fault": fault,
            "control": {
                "alive": control.alive,
                "state_age_s": age_s,
                "stalls": control.stats.stalls,
                "longest_stall_s": round(control.stats.longest_stall_s, 3),
                "tick_errors": control.stats.tick_errors,
                "loop_errors": control.stats.loop_errors,
                "jobs": control.stats.jobs,
                "ticks": control.stats.ticks,
                "frame_lag_ms": _percentiles_ms(list(self.frame_lag_ns)),
            },
            "sensors": {
                s.name: {
                    "arm": s.arm,
                    "kind": s.kind,
                    "frame_time_ns": s.frame_time_ns,
                    "marker_count": s.marker_count,
                    "frames": s.frames,
                    "stale": s.stale,
                }
                for s in list(self.sensors.values())
            },
            "recording": (snap.recording if snap is not None
                          else self.recording_status()).model_dump(),
            "controller_id": self.controller_id,
            "clients": [
                {
                    "id": c.id,
                    "role": c.role,
                    "client": c.label,
                    "sent": c.stats.sent,
                    "dropped": c.stats.dropped,
                    "uplink_dropped": c.stats.uplink_dropped,
                    "uplink_throttled_s": round(c.uplink.throttled_s, 3),
                    "pending": c.pending,
                    "errors": dict(c.stats.errors),
                }
                for c in list(self.hub.clients.values())
            ],
            "errors": dict(self.errors),
            "uplink_overflow": control.stats.dropped,
            "calibration": {
                "T_xr_world": self.calibration.T_xr_world.to_dict(),
                "default": self.calibration.is_default,
            },
        }
