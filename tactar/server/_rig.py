"""What the server streams and drives: the robot, arrow feeds, cameras and the recorder.

A :class:`Rig` is handed to :func:`tactar.server.create_app`; the app's lifespan opens and
closes it. Feeds publish from their own threads through a callback; the server moves the
data onto its event loop. Tests build rigs from doubles; ``tactar serve`` builds one from
the settings (:func:`tactar.server.build_rig`).
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from tactar.camera import FrameSource
from tactar.errors import SourceDisconnected
from tactar.robot import ArmState, Robot
from tactar.tactile import ArrowField, MarkerFrame, SensorProfile
from tactar.tactile.baseline import DisplayArrows
from tactar.teleop import HandSample

log = logging.getLogger("tactar.server")


@dataclass(frozen=True)
class ArrowSample:
    """One arrow frame of a sensor.

    Attributes:
        time_ns: capture time of the underlying image (int64 ns, monotonic clock).
        index: frame number within the sensor.
        field: arrows in the TCP frame of the sensor's arm.
        marker_count: markers of the frame (0 for force sensors).
    """

    time_ns: int
    index: int
    field: ArrowField
    marker_count: int


Publish = Callable[[ArrowSample], None]


class ArrowFeed(abc.ABC):
    """A sensor whose frames become arrow fields (optical tactile sensors)."""

    name: str
    arm: str
    kind: Literal["optical", "force"] = "optical"
    rate_hz: float
    marker_count: int = 0
    profile: SensorProfile | None = None
    """The sensor's model (its mount on the arm, display settings), when it has one."""

    @abc.abstractmethod
    def start(self, publish: Publish) -> None:
        """Begin delivering samples to ``publish`` (called from the feed's thread)."""

    @abc.abstractmethod
    def reset_reference(self) -> None:
        """Take the next frame as the undeformed reference."""

    @abc.abstractmethod
    def close(self) -> None: ...

    def observe_gripper(self, width_m: float, force_n: float) -> None:  # noqa: B027
        """The arm's measured gripper (for the display re-zero); optional."""

    def observe_state(self, state: ArmState) -> None:  # noqa: B027
        """The arm's whole state, every state tick (control thread); optional."""


def deliver_tracked(name: str, publish: Publish, callbacks: list[Callable[[MarkerFrame], None]],
                    frame: MarkerFrame, arrows: ArrowField) -> None:
    """Publish a frame tracked elsewhere (a worker process) and run the frame callbacks."""
    publish(ArrowSample(frame.time_ns, frame.index, arrows, frame.marker_count))
    for cb in callbacks:
        try:
            cb(frame)
        except Exception:
            log.exception("sensor %s: frame callback failed", name)


class TactileFeed(ArrowFeed):
    """A :class:`tactar.tactile.pipeline.TactilePipeline` as an arrow feed.

    The arrows are display arrows: when the gripper becomes stably closed the current flow
    becomes the display baseline (cleared when it opens), as in the paper's TactAR, so
    shear and twist stay readable under a firm grasp. Recorded flow stays raw.
    """

    def __init__(self, profile: SensorProfile, source: FrameSource, *, name: str, arm: str,
                 realtime: bool = False) -> None:
        from tactar.tactile.pipeline import TactilePipeline

        self.name = name
        self.arm = arm
        self.profile: SensorProfile = profile
        self.rate_hz = float(profile.fps)
        self.marker_count = profile.markers.count if profile.markers is not None else 0
        self._publish: Publish | None = None
        self._arrows = DisplayArrows(profile) if profile.markers is not None else None
        self.pipeline = TactilePipeline(
            profile, source, name=name, on_frame=self._on_frame, realtime=realtime
        )

    def _on_frame(self, frame: MarkerFrame) -> None:
        publish = self._publish
        if publish is None or not frame.frame_valid or self._arrows is None:
            return
        publish(ArrowSample(frame.time_ns, frame.index, self._arrows(frame), frame.marker_count))

    def observe_gripper(self, width_m: float, force_n: float) -> None:
        if self._arrows is not None:
            self._arrows.observe_gripper(width_m, force_n)

    def add_frame_callback(self, callback: Callable[[MarkerFrame], None]) -> None:
        """Also called (on the pipeline thread) with every tracked MarkerFrame."""
        self.pipeline.add_callback(callback)

    def start(self, publish: Publish) -> None:
        self._publish = publish
        self.pipeline.start()

    def reset_reference(self) -> None:
        self.pipeline.reset_reference()

    def close(self) -> None:
        self._publish = None
        self.pipeline.close()


class WrenchFeed(ArrowFeed):
    """An arm's TCP wrench as a force sensor: one force and one torque arrow (a force/torque
    sensor is a feed like the tactile ones; the page draws it the same way). It publishes
    from the state tick, with the arm state the tick has just read (no thread of its own,
    no second robot read)."""

    kind = "force"

    def __init__(self, arm: str, profile: SensorProfile, *, rate_hz: float) -> None:
        self.arm = arm
        self.name = f"{arm}/wrench"
        self.profile: SensorProfile = profile
        self.rate_hz = float(rate_hz)
        self.marker_count = 0
        self._publish: Publish | None = None
        self._index = 0

    def start(self, publish: Publish) -> None:
        self._publish = publish

    def observe_state(self, state: ArmState) -> None:
        from tactar.tactile.field import wrench_arrows

        publish = self._publish
        if publish is None:
            return
        try:
            field = wrench_arrows(self.profile, np.asarray(state.wrench_tcp))
        except ValueError:  # a non-finite wrench: nothing to draw
            return
        self._index += 1
        publish(ArrowSample(time.monotonic_ns(), self._index, field, 0))

    def reset_reference(self) -> None:
        """A force sensor has no tactile reference."""

    def close(self) -> None:
        self._publish = None


class CameraFeed:
    """Reads a :class:`FrameSource` on its own thread and publishes JPEGs at ``rate_hz``.

    Encoding happens on this thread, so a camera never holds up the state or arrow streams.
    """

    def __init__(self, source: FrameSource, *, name: str, rate_hz: float, jpeg_quality: int,
                 max_width_px: int = 640) -> None:
        self.source = source
        self.name = name
        self.rate_hz = float(rate_hz)
        self.jpeg_quality = int(jpeg_quality)
        self.max_width_px = int(max_width_px)
        self.frames = 0
        self.errors = 0
        self.listeners: list[Callable[[int, int, bytes], None]] = []
        """Also called with every JPEG (``(time_ns, index, jpeg)``), e.g. the recorder."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, publish: Callable[[int, int, bytes], None]) -> None:
        """``publish(time_ns, index, jpeg)`` is called from the camera thread."""
        self._thread = threading.Thread(
            target=self._run, args=(publish,), name=f"camera-{self.name}", daemon=True
        )
        self._thread.start()

    def _encode(self, image: np.ndarray) -> bytes:
        import cv2

        if image.shape[1] > self.max_width_px:
            scale = self.max_width_px / image.shape[1]
            size = (self.max_width_px, max(1, round(image.shape[0] * scale)))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError("JPEG encoding failed")
        return buf.tobytes()

    def _run(self, publish: Callable[[int, int, bytes], None]) -> None:
        """Open, read and close the source on this one thread (a simulated camera's GL
        context, like many camera drivers, belongs to the thread that uses it)."""
        try:
            self.source.open()
        except Exception as exc:  # a camera that cannot open must not stop the server
            log.error("camera %s did not open: %s", self.name, exc)
            return
        try:
            self._loop(publish)
        finally:
            self._close_source()

    def _loop(self, publish: Callable[[int, int, bytes], None]) -> None:
        period_s = 1.0 / self.rate_hz
        next_t = time.monotonic()
        slack_s = 0.3 * period_s  # a frame a little early still counts for its slot
        while not self._stop.is_set():
            t_read = time.monotonic()
            try:
                frame = self.source.read()
            except SourceDisconnected as exc:
                log.warning("camera %s disconnected: %s", self.name, exc)
                self.errors += 1
                self._stop.wait(0.5)
                continue
            except Exception as exc:
                log.exception("camera %s failed: %s", self.name, exc)
                self.errors += 1
                self._stop.wait(0.5)
                continue
            if frame is None:
                break
            now = time.monotonic()
            if now >= next_t - slack_s:
                next_t = max(next_t + period_s, now - slack_s)
                try:
                    jpeg = self._encode(frame.image)
                    publish(frame.time_ns, frame.index, jpeg)
                    for listener in self.listeners:
                        listener(frame.time_ns, frame.index, jpeg)
                    self.frames += 1
                except Exception as exc:
                    log.warning("camera %s frame dropped: %s", self.name, exc)
                    self.errors += 1
            elif now - t_read < 0.001:  # a source that does not block: do not spin
                self._stop.wait(next_t - slack_s - now)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                log.warning("camera %s thread did not stop in 5 s", self.name)
        else:
            self._close_source()

    def _close_source(self) -> None:
        try:
            self.source.close()
        except Exception as exc:
            log.warning("camera %s did not close cleanly: %s", self.name, exc)


class EpisodeRecorder(Protocol):
    """What the buttons drive. The recorder subsystem implements it; see docs/protocol.md."""

    def start_episode(self) -> None: ...
    def stop_episode(self) -> None: ...
    def discard_episode(self) -> None: ...
    def status(self) -> dict[str, object]:
        """``state`` ("idle"/"recording"), ``episode``, ``elapsed_s``, ``saved``, ``recorder``."""
        ...


class NullRecorder:
    """Keeps the episode state machine without writing anything (no recorder attached)."""

    def __init__(self) -> None:
        self._started_ns: int | None = None
        self._episode = 0
        self._saved = 0

    def start_episode(self) -> None:
        if self._started_ns is None:
            self._started_ns = time.monotonic_ns()

    def stop_episode(self) -> None:
        if self._started_ns is not None:
            self._started_ns = None
            self._episode += 1
            self._saved += 1

    def discard_episode(self) -> None:
        if self._started_ns is not None:
            self._started_ns = None
        elif self._saved > 0:
            self._saved -= 1
            self._episode -= 1

    def status(self) -> dict[str, object]:
        started_ns = self._started_ns
        recording = started_ns is not None
        elapsed = (time.monotonic_ns() - started_ns) * 1e-9 if started_ns is not None else 0.0
        return {
            "state": "recording" if recording else "idle",
            "episode": self._episode,
            "elapsed_s": elapsed,
            "saved": self._saved,
            "recorder": "none",
        }


@dataclass
class Rig:
    """The hardware (or simulation) one server drives.

    Attributes:
        robot: the arms; the lifespan connects and closes it.
        feeds: tactile sensors, each attached to an arm of ``robot``.
        cameras: image streams for the page.
        recorder: what A / B drive.
        wrench_profile: force profile (``ft-6axis``) for the per-arm wrench arrow, or None.
        on_open / on_close: extra hooks (start / stop a simulator thread, the recorder).
        task: the simulated task the robot performs (its objects and score), or None.
        controller_listener: called on the control thread with every tracked controller
            sample, ``(hand, sample, engaged)`` (the recorder's controller track).
        simulated: the arms are simulated (the page shows their twin opaque, even in AR).
    """

    robot: Robot
    feeds: list[ArrowFeed] = field(default_factory=list)
    cameras: list[CameraFeed] = field(default_factory=list)
    recorder: EpisodeRecorder = field(default_factory=NullRecorder)
    wrench_profile: SensorProfile | None = None
    on_open: list[Callable[[], object]] = field(default_factory=list)
    on_close: list[Callable[[], object]] = field(default_factory=list)
    controller_listener: Callable[[str, HandSample, bool], None] | None = None
    task: Any = None
    simulated: bool = False

    def open(self) -> None:
        self.robot.connect()
        for hook in self.on_open:
            hook()

    def close(self) -> None:
        for feed in self.feeds:
            _quietly(feed.close, f"sensor {feed.name}")
        for cam in self.cameras:
            _quietly(cam.close, f"camera {cam.name}")
        for hook in self.on_close:
            _quietly(hook, "close hook")
        _quietly(self.robot.close, "robot")


def _quietly(fn: Callable[[], object], what: str) -> None:
    try:
        fn()
    except Exception as exc:
        log.warning("%s did not close cleanly: %s", what, exc)


def at_sim_rate(robot: Any, rate_hz: float, fn: Callable[[Any], None], *,
                when: Callable[[], bool] | None = None) -> None:
    """Call ``fn(sim)`` on the simulation thread, after a physics tick, at most ``rate_hz``
    times per simulated second while ``when()`` (a consistent state: the physics is not
    running)."""
    period_ns = round(1e9 / rate_hz)
    due = {"t": 0}

    def on_tick(sim: Any) -> None:
        if (when is None or when()) and sim.time_ns >= due["t"]:
            due["t"] = sim.time_ns + period_ns
            fn(sim)

    robot.add_tick_callback(on_tick)
