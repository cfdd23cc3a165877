"""The live tactile pipeline: a source thread that tracks every frame and never dies.

Bad frames are marked invalid, a reference that does not show the grid is retried on
the next frame, and a disconnected camera is reported and reopened; the process using
the pipeline keeps running through all of it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from tactar.camera import Frame, FrameSource
from tactar.errors import GridMismatchError, InputError, SourceDisconnected
from tactar.tactile._image import to_working_image
from tactar.tactile._profile import SensorProfile
from tactar.tactile._types import MarkerFrame
from tactar.tactile.track import MarkerTracker, TrackerConfig

log = logging.getLogger(__name__)

PipelineStatus = Literal["idle", "waiting-reference", "tracking", "disconnected", "ended", "closed"]


@dataclass
class PipelineStats:
    frames: int = 0
    invalid_frames: int = 0
    bad_images: int = 0
    disconnects: int = 0
    last_error: str | None = None


class TactilePipeline:
    """Tracks the frames of ``source`` in a background thread.

    Args:
        profile: the sensor's profile.
        source: where images come from (camera, video, simulator).
        name: this sensor's name in the system (e.g. "left_gelsight").
        on_frame: called from the pipeline thread with every MarkerFrame; keep it short.
        realtime: pace finite sources (files) at the profile's frame rate.
    """

    def __init__(
        self,
        profile: SensorProfile,
        source: FrameSource,
        *,
        name: str,
        tracker_config: TrackerConfig | None = None,
        on_frame: Callable[[MarkerFrame], None] | None = None,
        realtime: bool = False,
    ) -> None:
        self.profile = profile
        self.source = source
        self.name = name
        self.tracker = MarkerTracker(profile, tracker_config)
        self.stats = PipelineStats()
        self.status: PipelineStatus = "idle"
        self._callbacks: list[Callable[[MarkerFrame], None]] = [on_frame] if on_frame else []
        self._realtime = realtime
        self._lock = threading.Lock()
        self._latest: MarkerFrame | None = None
        self._latest_image: NDArray[np.uint8] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def add_callback(self, callback: Callable[[MarkerFrame], None]) -> None:
        self._callbacks.append(callback)

    def start(self) -> TactilePipeline:
        if self._thread is not None:
            raise RuntimeError("pipeline already started")
        self._thread = threading.Thread(target=self._run, name=f"tactile-{self.name}", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        try:
            self.source.close()
        except Exception:  # closing a broken device must not raise out of shutdown
            log.exception("%s: closing the source failed", self.name)
        self.status = "closed"

    def __enter__(self) -> TactilePipeline:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def latest(self) -> MarkerFrame | None:
        with self._lock:
            return self._latest

    def latest_image(self) -> NDArray[np.uint8] | None:
        """The newest working image (for streaming the tactile camera)."""
        with self._lock:
            return self._latest_image

    def reset_reference(self) -> None:
        """Re-zero the flow at the next frame (thread-safe)."""
        self.tracker.reset_reference()

    def wait_for_frames(self, count: int, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.stats.frames >= count:
                return True
            time.sleep(0.005)
        return False

    # -- thread ----------------------------------------------------------------------
    def _run(self) -> None:
        opened = False
        period_s = 1.0 / self.profile.fps
        while not self._stop.is_set():
            try:
                if not opened:
                    self.source.open()
                    opened = True
                    self.status = "waiting-reference"
                started = time.monotonic()
                frame = self.source.read()
                if frame is None:
                    self.status = "ended"
                    return
                self.process(frame)
                if self._realtime:
                    self._stop.wait(max(0.0, period_s - (time.monotonic() - started)))
            except SourceDisconnected as exc:
                self.stats.disconnects += 1
                self.stats.last_error = str(exc)
                if self.status != "disconnected":
                    log.error("%s: %s; retrying", self.name, exc)
                self.status = "disconnected"
                self._stop.wait(0.5)
            except InputError as exc:
                # a source that cannot be opened at all (missing file, corrupt video)
                self.stats.last_error = str(exc)
                log.error("%s: %s", self.name, exc)
                self.status = "ended"
                return

    def process(self, frame: Frame) -> MarkerFrame | None:
        """Track one frame (also usable synchronously, without the thread)."""
        try:
            image = to_working_image(frame.image, self.profile)
            marker_frame = self.tracker.update(image, time_ns=frame.time_ns, index=frame.index)
        except GridMismatchError as exc:
            self.stats.bad_images += 1
            if self.stats.last_error != str(exc):
                log.warning("%s: %s; retrying with the next frame", self.name, exc)
            self.stats.last_error = str(exc)
            self.status = "waiting-reference"
            return None
        except InputError as exc:
            self.stats.bad_images += 1
            self.stats.invalid_frames += 1
            self.stats.last_error = str(exc)
            log.warning("%s: frame %d rejected: %s", self.name, frame.index, exc)
            return None
        self.stats.frames += 1
        if not marker_frame.frame_valid:
            self.stats.invalid_frames += 1
        self.status = "tracking"
        with self._lock:
            self._latest = marker_frame
            self._latest_image = image
        for callback in self._callbacks:
            try:
                callback(marker_frame)
            except Exception:
                log.exception("%s: frame callback failed", self.name)
        return marker_frame
