"""The frame type and the source protocol shared by real and simulated cameras."""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass
from types import TracebackType

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Frame:
    """One image.

    Attributes:
        image: (H, W, 3) uint8 BGR (OpenCV order) or (H, W) uint8 grey.
        time_ns: capture time, int64 ns.
        index: frame number within its source, from 0.
    """

    image: NDArray[np.uint8]
    time_ns: int
    index: int


class FrameSource(abc.ABC):
    """A stream of frames with explicit open/close; iterating yields until the end."""

    name: str = "source"

    @abc.abstractmethod
    def open(self) -> None: ...

    @abc.abstractmethod
    def read(self) -> Frame | None:
        """The next frame, or None at the end of a finite source.

        Raises :class:`tactar.errors.SourceDisconnected` when a live source stops.
        """

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> FrameSource:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame
