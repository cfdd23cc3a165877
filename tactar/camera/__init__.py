"""Image sources: OpenCV cameras, video files, image folders, and simulated cameras.

Every source yields :class:`Frame` objects with the capture time on one clock
(``time.monotonic_ns`` unless the source knows better) and implements :class:`FrameSource`.
"""

from tactar.camera._frame import Frame, FrameSource
from tactar.camera._sources import CameraSource, ImageFolderSource, VideoFileSource, open_source

__all__ = [
    "CameraSource",
    "Frame",
    "FrameSource",
    "ImageFolderSource",
    "VideoFileSource",
    "open_source",
]
