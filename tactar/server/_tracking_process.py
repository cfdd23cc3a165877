"""Tactile tracking in a worker process, so it never waits for the server's GIL.

In one process the tracker's many short NumPy/OpenCV calls queue behind the event loop,
the control thread and the cameras for the interpreter lock: a 1.3 ms frame takes 5-8 ms
there. :class:`ProcessTactileFeed` opens the source, tracks and computes the display
arrows in a child process and sends each finished frame (the MarkerFrame and its arrows,
a few KiB) over a pipe; the server only forwards it.

The source is made in the child by ``source_factory`` (picklable: a module-level function,
a class, or ``functools.partial`` of one), e.g. ``partial(open_source, "/dev/video2")``.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import threading
from collections.abc import Callable
from typing import Any

from tactar.camera import FrameSource
from tactar.server._rig import ArrowFeed, Publish, deliver_tracked
from tactar.tactile import MarkerFrame, SensorProfile

log = logging.getLogger("tactar.server")


def _worker(profile_json: str, source_factory: Callable[[], FrameSource], name: str,
            conn: Any) -> None:
    """Child process: track, compute display arrows, send; obey reset / gripper / stop."""
    import cv2

    cv2.setNumThreads(1)  # one frame at a time: OpenCV's own thread pool only adds contention
    from tactar.tactile.baseline import DisplayArrows
    from tactar.tactile.pipeline import TactilePipeline

    profile = SensorProfile.model_validate_json(profile_json)
    display = DisplayArrows(profile)

    def on_frame(frame: MarkerFrame) -> None:
        if not frame.frame_valid:
            return
        arrows = display(frame)
        with contextlib.suppress(OSError, EOFError, BrokenPipeError):
            conn.send(("frame", frame, arrows))

    pipeline = TactilePipeline(profile, source_factory(), name=name, on_frame=on_frame)
    pipeline.start()
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            if msg[0] == "stop":
                break
            if msg[0] == "reset":
                pipeline.reset_reference()
            elif msg[0] == "gripper":
                display.observe_gripper(msg[1], msg[2])
    finally:
        pipeline.close()


class ProcessTactileFeed(ArrowFeed):
    """An optical tactile sensor tracked in its own process (see the module docstring).

    Args:
        profile: the sensor's profile.
        source_factory: makes the image source in the child process (picklable).
        name: the sensor's name in the system.
        arm: the arm it is mounted on.
    """

    def __init__(self, profile: SensorProfile, source_factory: Callable[[], FrameSource], *,
                 name: str, arm: str) -> None:
        self.name = name
        self.arm = arm
        self.profile: SensorProfile = profile
        self.rate_hz = float(profile.fps)
        self.marker_count = profile.markers.count if profile.markers is not None else 0
        self._factory = source_factory
        self._callbacks: list[Callable[[MarkerFrame], None]] = []
        self._send_lock = threading.Lock()
        self._conn: Any = None
        self._proc: Any = None
        self._reader: threading.Thread | None = None
        self.frames = 0

    def add_frame_callback(self, callback: Callable[[MarkerFrame], None]) -> None:
        """Also called (on the feed's reader thread) with every tracked MarkerFrame."""
        self._callbacks.append(callback)

    def start(self, publish: Publish) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._conn = parent
        self._proc = ctx.Process(
            target=_worker,
            args=(self.profile.model_dump_json(), self._factory, self.name, child),
            name=f"tactar-tracking-{self.name}",
            daemon=True,
        )
        self._proc.start()
        child.close()
        self._reader = threading.Thread(target=self._read, args=(publish,),
                                        name=f"tactar-feed-{self.name}", daemon=True)
        self._reader.start()

    def _read(self, publish: Publish) -> None:
        while True:
            try:
                kind, frame, arrows = self._conn.recv()
            except (EOFError, OSError):
                return
            except Exception as exc:  # a frame that does not unpickle: skip it
                log.warning("sensor %s: bad frame from the tracking process: %s", self.name, exc)
                continue
            if kind != "frame":
                continue
            self.frames += 1
            deliver_tracked(self.name, publish, self._callbacks, frame, arrows)

    def _send(self, *msg: object) -> None:
        conn = self._conn
        if conn is None:
            return
        with self._send_lock, contextlib.suppress(OSError, EOFError, BrokenPipeError):
            conn.send(msg)

    def reset_reference(self) -> None:
        self._send("reset")

    def observe_gripper(self, width_m: float, force_n: float) -> None:
        self._send("gripper", float(width_m), float(force_n))

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def close(self) -> None:
        self._send("stop")
        if self._proc is not None:
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._reader is not None:
            self._reader.join(timeout=2.0)
