"""One server's parts wired together: the rig, the control thread, who controls, the uplink
handler, the downlink streams and the REST view.

Threads: the event loop only moves bytes (``open_client``, ``receive_*``, ``close_client``
and the hub). Everything that decides or touches the robot runs on the control thread
(:mod:`tactar.server._control`): message handling (:mod:`tactar.server._uplink`), control
hand-over (:mod:`tactar.server._arbiter`), the teleoperator, the deadman and the state
tick (:mod:`tactar.server._downlink`). Feeds and cameras pack their binary frames on their
own threads. Whatever goes to a client is handed to the loop with
``loop.call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import functools
import logging
import secrets
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

from tactar.server import _messages as m
from tactar.server._arbiter import ControlArbiter
from tactar.server._control import ControlThread
from tactar.server._downlink import Downlink
from tactar.server._hub import Client, Hub
from tactar.server._rest import ApiState, Health, api_state, health
from tactar.server._rig import Rig, WrenchFeed
from tactar.server._settings import ServeSettings
from tactar.server._uplink import Uplink
from tactar.teleop import Teleoperator, XRCalibration, load_calibration

if TYPE_CHECKING:
    from tactar.server._policy import LivePolicy

log = logging.getLogger("tactar.server")


class ServerCore:
    """Connections, control, teleoperation and the downlink streams of one server."""

    def __init__(self, settings: ServeSettings, rig: Rig, *, token: str) -> None:
        self.settings = settings
        self.rig = rig
        self.robot = rig.robot
        self.token = token
        self.hub = Hub()
        self.errors: Counter[str] = Counter()
        self.calibration: XRCalibration = load_calibration(
            settings.calibration_dir, xr_origin_in_world_m=settings.teleop.xr_origin_in_world_m
        )
        if rig.wrench_profile is not None:
            rig.feeds += [WrenchFeed(arm, rig.wrench_profile, rate_hz=settings.streams.state_hz)
                          for arm in self.robot.arm_names]
        self.uplink = Uplink(self)
        self.teleop = Teleoperator(self.robot, settings.teleop, on_action=self.uplink.on_action)
        self.arbiter = ControlArbiter(self)
        self.downlink = Downlink(self)
        self.policy: LivePolicy | None = None
        if settings.policy is not None:
            from tactar.server._policy import LivePolicy

            self.policy = LivePolicy(self, settings.policy,
                                     max_contact_force_n=settings.policy_max_force_n,
                                     realtime_priority=settings.policy_realtime_priority)
            self.teleop.shared = True
        self.ready = False
        self.loop: asyncio.AbstractEventLoop | None = None
        self.frame_lag_ns: collections.deque[int] = collections.deque(maxlen=4096)
        """Controller frame arrived -> its commands sent to the robot, newest frames."""
        self._stall_s = 0.0  # set by the watchdog: the clutch is released on the next beat
        self.control = ControlThread(
            self.downlink.tick,
            period_s=1.0 / settings.streams.state_hz,
            lane_limit=settings.streams.uplink_queue,
            priority_lane=lambda: self.arbiter.controller_id,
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

    @property
    def controller_id(self) -> int | None:
        return self.arbiter.controller_id

    def driver(self, arm: str) -> Literal["teleop", "policy", "hold"]:
        """Who drives ``arm``: the operator's engaged clutch, the policy, or nobody."""
        if self.policy is not None:
            return self.policy.driver(arm)
        return "teleop" if self.teleop.status(arm).engaged else "hold"

    # ------------------------------------------------------------------ lifetime

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.downlink.started_ns = time.monotonic_ns()
        await asyncio.to_thread(self.rig.open)
        await asyncio.to_thread(self._start_feeds)  # worker processes take a moment
        self.control.start()
        if self.policy is not None:
            self.policy.start()
        self.ready = True

    def _start_feeds(self) -> None:
        for feed in self.rig.feeds:
            feed.start(self.downlink.arrow_publisher(feed.name))
        for cam in self.rig.cameras:
            cam.start(self.downlink.camera_publisher(cam.name))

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
        if self.policy is not None:
            self.policy.close()
        self.control.stop()
        with contextlib.suppress(Exception):
            self.teleop.release_all("server stopping")
        self._recorder_worker.shutdown(wait=True)
        self.rig.close()

    # ---------------------------------------------------- event loop side (I/O)

    def token_ok(self, token: str | None) -> bool:
        return token is not None and secrets.compare_digest(token.encode(), self.token.encode())

    def open_client(self, client: Client) -> None:
        self.hub.add(client)
        self.control.submit(self.arbiter.connect, client, lane=client.id, bounded=False)

    def receive_text(self, client: Client, text: str) -> None:
        received_ns = client.last_received_ns or time.monotonic_ns()
        if not self.control.submit(self.uplink.handle_text, client, text, received_ns,
                                   lane=client.id):
            client.stats.uplink_dropped += 1  # only this client's messages are lost

    def receive_bytes(self, client: Client, data: bytes) -> None:
        if not self.control.submit(self.uplink.handle_bytes, client, data, lane=client.id):
            client.stats.uplink_dropped += 1

    def close_client(self, client: Client) -> None:
        self.hub.remove(client)
        self.control.submit(self.arbiter.disconnect, client, lane=client.id, bounded=False)

    def to_loop(self, fn: Callable[..., object], *args: object) -> None:
        """Run ``fn(*args)`` on the event loop (from any thread)."""
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(functools.partial(fn, *args))

    def schedule_close(self, client: Client, code: int) -> None:
        """On the loop: close ``client`` once its pending replies went out (<= 1 s)."""
        asyncio.get_running_loop().create_task(self._close_after_flush(client, code))

    async def _close_after_flush(self, client: Client, code: int) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 1.0
        while client.pending and loop.time() < deadline:
            await asyncio.sleep(0.01)
        with contextlib.suppress(Exception):
            await client.ws.close(code=code)

    # ------------------------------------------------------------- control loop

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

    def after_stall_if_any(self) -> None:
        """Control thread: the first beat after a stall releases every clutch."""
        if not self._stall_s:
            return
        stalled_s, self._stall_s = self._stall_s, 0.0
        ms = round(max(stalled_s, self.control.stats.longest_stall_s) * 1000)
        self.teleop.release_all(f"control loop stalled for {ms} ms; press grip again")
        self.errors["control_stall"] += 1

    # ------------------------------------------------------------------ episodes

    def episodes(self, what: str) -> None:
        """``start_episode`` / ``stop_episode`` / ``discard_episode`` on the episode
        worker (finalising a file takes a while), then tell everyone."""

        def run() -> None:
            try:
                getattr(self.rig.recorder, what)()
            except Exception as exc:
                log.error("recorder %s failed: %s", what, exc)
            self.downlink.event("recording", self.recording_status().model_dump())

        with contextlib.suppress(RuntimeError):  # shutting down
            self._recorder_worker.submit(run)

    def recording_status(self) -> m.RecordingStatus:
        try:
            return m.RecordingStatus.model_validate(self.rig.recorder.status())
        except Exception as exc:
            log.warning("recorder status unreadable: %s", exc)
            return m.RecordingStatus()

    # ------------------------------------------------------------------ REST

    def api_state(self) -> ApiState:
        return api_state(self)

    def health(self) -> Health:
        return health(self)

    def rig_info(self) -> m.RigInfo:
        return self.downlink.rig_info()
