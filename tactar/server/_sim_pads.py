"""Simulated tactile pads tracked in one worker process, as real sensors are.

In the server process, drawing a pad's marker image and tracking it (about 1.3 ms of many
short NumPy/OpenCV calls per frame, four pads at 25-30 Hz on a bimanual rig) competes for
the interpreter lock with the physics, the control thread and the event loop; every
MuJoCo call of the physics releases that lock and then waits behind them, and the
simulation falls behind the wall clock. Here the simulator only computes where the
markers are (a few microseconds, :class:`tactar.sim.SimTactileSensor`); one child process
draws each pad's image from those positions with the pad's own renderer settings, runs
the real tracker on it and sends the MarkerFrame and its display arrows back. The images
still go through the same tracker as a real sensor's.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import queue
import threading
from collections.abc import Callable
from typing import Any

from tactar.server._rig import ArrowFeed, Publish, deliver_tracked
from tactar.tactile import MarkerFrame, SensorProfile

log = logging.getLogger("tactar.server")


def _worker(conn: Any) -> None:
    """Child process: draw, track, send; one pad after another on one thread."""
    import cv2

    cv2.setNumThreads(1)
    from tactar.camera import Frame, FrameSource
    from tactar.tactile.baseline import DisplayArrows
    from tactar.tactile.pipeline import TactilePipeline
    from tactar.tactile.synth import TactileImageRenderer

    class _NoSource(FrameSource):  # frames are handed to TactilePipeline.process
        def open(self) -> None: ...
        def read(self) -> Frame | None:
            return None
        def close(self) -> None: ...

    pads: dict[str, tuple[TactileImageRenderer, TactilePipeline, DisplayArrows]] = {}
    with contextlib.suppress(OSError, EOFError, BrokenPipeError):
        conn.send(("ready", "", None, None))

    def send_frame(name: str, display: DisplayArrows) -> Callable[[MarkerFrame], None]:
        def on_frame(frame: MarkerFrame) -> None:
            if frame.frame_valid:
                with contextlib.suppress(OSError, EOFError, BrokenPipeError):
                    conn.send(("frame", name, frame, display(frame)))

        return on_frame

    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        kind, name = msg[0], msg[1] if len(msg) > 1 else ""
        if kind == "stop":
            return
        if kind == "add":
            profile = SensorProfile.model_validate_json(msg[2])
            renderer = TactileImageRenderer(profile, **msg[3])
            display = DisplayArrows(profile)
            pipeline = TactilePipeline(profile, _NoSource(), name=name,
                                       on_frame=send_frame(name, display))
            pads[name] = (renderer, pipeline, display)
            continue
        pad = pads.get(name)
        if pad is None:
            continue
        renderer, pipeline, display = pad
        try:
            if kind == "sample":
                _, _, time_ns, index, positions = msg
                pipeline.process(Frame(renderer.render(positions), time_ns, index))
            elif kind == "reset":
                pipeline.reset_reference()
            elif kind == "gripper":
                display.observe_gripper(msg[2], msg[3])
        except Exception:  # one bad sample must not end the worker
            log.exception("simulated pad %s: %s failed", name, kind)


class SimPadWorker:
    """The child process of all simulated pads of one server, and its two pipe threads.

    Messages to the child go through a queue that any thread may fill without waiting
    (the simulation thread hands its samples here); one thread writes them to the pipe,
    one reads the tracked frames and hands each to its pad's feed.
    """

    def __init__(self, *, start_timeout_s: float = 60.0) -> None:
        self._start_timeout_s = start_timeout_s
        self._ready = threading.Event()
        self._feeds: dict[str, SimPadFeed] = {}
        self._outbox: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._conn: Any = None
        self._proc: Any = None
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    def send(self, *msg: Any) -> None:
        """Queue a message for the child (never blocks)."""
        self._outbox.put(msg)

    def attach(self, feed: SimPadFeed) -> None:
        with self._lock:
            self._feeds[feed.name] = feed
            if self._proc is None:
                self._start()
        image_options = dict(feed.sensor.image_options)
        self.send("add", feed.name, feed.profile.model_dump_json(), image_options)

    def detach(self, feed: SimPadFeed) -> None:
        with self._lock:
            self._feeds.pop(feed.name, None)
            if not self._feeds:
                self._stop()

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._conn = parent
        self._proc = ctx.Process(target=_worker, args=(child,), name="tactar-sim-pads",
                                 daemon=True)
        self._proc.start()
        child.close()
        self._threads = [
            threading.Thread(target=self._write, name="tactar-sim-pads-out", daemon=True),
            threading.Thread(target=self._read, name="tactar-sim-pads-in", daemon=True),
        ]
        for t in self._threads:
            t.start()
        # the server is ready only when its sensors are: wait for the child's imports
        if not self._ready.wait(self._start_timeout_s):
            log.error("the simulated-pad worker did not start within %.0f s",
                      self._start_timeout_s)

    def _write(self) -> None:
        while (msg := self._outbox.get()) is not None:
            try:
                self._conn.send(msg)
            except (OSError, EOFError, BrokenPipeError):
                return

    def _read(self) -> None:
        while True:
            try:
                kind, name, frame, arrows = self._conn.recv()
            except (EOFError, OSError):
                return
            except Exception as exc:  # a frame that does not unpickle: skip it
                log.warning("simulated pads: bad frame from the worker: %s", exc)
                continue
            if kind == "ready":
                self._ready.set()
                continue
            feed = self._feeds.get(name)
            if kind == "frame" and feed is not None:
                feed.deliver(frame, arrows)

    def _stop(self) -> None:
        self.send("stop")
        self._outbox.put(None)
        if self._proc is not None:
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
        for t in self._threads:
            t.join(timeout=2.0)
        self._proc = self._conn = None
        self._threads = []
        self._outbox = queue.SimpleQueue()
        self._ready.clear()

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()


class SimPadFeed(ArrowFeed):
    """A simulated pad (:class:`tactar.sim.SimTactileSensor`) tracked by a
    :class:`SimPadWorker`; an arrow feed like any other sensor."""

    def __init__(self, sensor: Any, worker: SimPadWorker, *, arm: str) -> None:
        if sensor.renderer is None:
            raise ValueError(f"simulated pad {sensor.name} renders no images")
        self.sensor = sensor
        self.name = sensor.name
        self.arm = arm
        self.profile: SensorProfile = sensor.profile
        self.rate_hz = float(sensor.profile.fps)
        self.marker_count = sensor.profile.markers.count if sensor.profile.markers else 0
        self._worker = worker
        self._publish: Publish | None = None
        self._callbacks: list[Callable[[MarkerFrame], None]] = []
        self.frames = 0
        sensor.add_sample_listener(self._on_sample)

    def add_frame_callback(self, callback: Callable[[MarkerFrame], None]) -> None:
        """Also called (on the worker's reader thread) with every tracked MarkerFrame."""
        self._callbacks.append(callback)

    def _on_sample(self, sample: Any) -> None:  # simulation thread: hand over, no work
        if self._publish is not None:
            self._worker.send("sample", self.name, sample.time_ns, sample.index,
                              sample.positions_px)

    def deliver(self, frame: MarkerFrame, arrows: Any) -> None:
        publish = self._publish
        if publish is None:
            return
        self.frames += 1
        deliver_tracked(self.name, publish, self._callbacks, frame, arrows)

    def start(self, publish: Publish) -> None:
        self._worker.attach(self)
        self.sensor.attach()
        self._publish = publish

    def reset_reference(self) -> None:
        self._worker.send("reset", self.name)

    def observe_gripper(self, width_m: float, force_n: float) -> None:
        self._worker.send("gripper", self.name, float(width_m), float(force_n))

    def close(self) -> None:
        self._publish = None
        self.sensor.detach()
        self._worker.detach(self)
