"""OpenCV-backed frame sources: live cameras, video files and folders of images."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from tactar.camera._frame import Frame, FrameSource
from tactar.errors import InputError, SourceDisconnected

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class VideoFileSource(FrameSource):
    """Frames of a video file; time stamps from the file's frame rate."""

    def __init__(self, path: str | Path, *, fps: float | None = None) -> None:
        self.path = Path(path)
        self.name = self.path.name
        self._fps_override = fps
        self._cap: cv2.VideoCapture | None = None
        self._index = 0
        self.fps = 0.0

    def open(self) -> None:
        if not self.path.is_file():
            raise InputError(f"video {self.path} does not exist")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise InputError(f"cannot open {self.path} as a video (corrupt or unknown format)")
        self._cap = cap
        self.fps = self._fps_override or cap.get(cv2.CAP_PROP_FPS) or 30.0
        self._index = 0

    @property
    def frame_count(self) -> int | None:
        """Frames the container declares (None when unknown or not open)."""
        if self._cap is None:
            return None
        return int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None

    def read(self) -> Frame | None:
        if self._cap is None:
            raise RuntimeError("source is not open; use it as a context manager or call open()")
        ok, image = self._cap.read()
        if not ok or image is None:
            if self._index == 0:
                raise InputError(f"{self.path} holds no readable frame (corrupt video?)")
            return None
        frame = Frame(
            image=cast("NDArray[np.uint8]", image),  # VideoCapture delivers 8-bit BGR
            time_ns=round(self._index * 1e9 / self.fps),
            index=self._index,
        )
        self._index += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderSource(FrameSource):
    """Images of a folder sorted by file name; time stamps at ``fps``."""

    def __init__(self, path: str | Path, *, fps: float = 30.0) -> None:
        self.path = Path(path)
        self.name = self.path.name
        self.fps = fps
        self._files: list[Path] = []
        self._index = 0

    def open(self) -> None:
        if not self.path.is_dir():
            raise InputError(f"{self.path} is not a folder")
        self._files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise InputError(f"{self.path} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        self._index = 0

    @property
    def frame_count(self) -> int | None:
        return len(self._files) or None

    def read(self) -> Frame | None:
        if self._index >= len(self._files):
            return None
        path = self._files[self._index]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(f"{path} is not a readable image")
        frame = Frame(
            image=cast("NDArray[np.uint8]", image),  # IMREAD_COLOR: 8-bit BGR
            time_ns=round(self._index * 1e9 / self.fps),
            index=self._index,
        )
        self._index += 1
        return frame

    def close(self) -> None:
        self._files = []


class CameraSource(FrameSource):
    """A live OpenCV camera (index or device path) that survives being unplugged.

    ``read`` raises :class:`SourceDisconnected` with the reason when a frame cannot be
    had; the next ``read`` tries to reopen the device at most every ``retry_s``.
    """

    def __init__(
        self,
        device: int | str,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        retry_s: float = 1.0,
    ) -> None:
        self.device = device
        self.name = f"camera:{device}"
        self.width, self.height, self.fps = width, height, fps
        self.retry_s = retry_s
        self._cap: cv2.VideoCapture | None = None
        self._index = 0
        self._last_attempt = -np.inf

    def _try_open(self) -> None:
        self._last_attempt = time.monotonic()
        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            cap.release()
            raise SourceDisconnected(f"camera {self.device!r} cannot be opened (unplugged?)")
        if self.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        if self.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        self._cap = cap

    def open(self) -> None:
        self._try_open()

    def read(self) -> Frame | None:
        if self._cap is None:
            wait = self.retry_s - (time.monotonic() - self._last_attempt)
            if wait > 0:
                time.sleep(wait)
            self._try_open()
            log.info("camera %r reconnected", self.device)
        assert self._cap is not None
        ok, image = self._cap.read()
        if not ok or image is None:
            self._cap.release()
            self._cap = None
            raise SourceDisconnected(f"camera {self.device!r} stopped delivering frames")
        frame = Frame(image=cast("NDArray[np.uint8]", image), time_ns=time.monotonic_ns(),
                      index=self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def open_source(spec: str | Path, *, fps: float | None = None) -> FrameSource:
    """A source from a command-line spec: a folder, a video file, a camera index or /dev path."""
    text = str(spec)
    if text.isdigit():
        return CameraSource(int(text), fps=fps)
    if text.startswith("/dev/"):
        return CameraSource(text, fps=fps)
    path = Path(text)
    if path.is_dir():
        return ImageFolderSource(path, fps=fps or 30.0)
    if path.is_file():
        return VideoFileSource(path, fps=fps)
    raise InputError(f"{text} is neither a folder, a video file nor a camera (index or /dev/...)")
