"""Per-frame outputs of the tactile pipeline, shared by the server, recorder and policy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class MarkerFrame:
    """Tracked markers of one optical tactile frame.

    Attributes:
        time_ns: capture time of the image (int64 ns).
        index: frame number within the source.
        reference_px: (N, 2) marker positions D0 in the reference frame, pixel (x, y).
        flow_px: (N, 2) displacement F_t = D_t - D0 in pixels (raw: never display-zeroed).
        valid: (N,) marker detected in this frame.
        inferred: (N,) marker not detected; its flow was inferred from its neighbours.
        frame_valid: False for a dark/empty/unusable frame (the track is kept as it was).
        image_size: (width, height) of the working image, for normalised units.
    """

    time_ns: int
    index: int
    reference_px: NDArray[np.float64]
    flow_px: NDArray[np.float64]
    valid: NDArray[np.bool_]
    inferred: NDArray[np.bool_]
    frame_valid: bool
    image_size: tuple[int, int]

    @property
    def marker_count(self) -> int:
        return int(self.reference_px.shape[0])

    @property
    def reference_norm(self) -> NDArray[np.float64]:
        """Reference positions divided by the image size, in [0, 1]."""
        return self.reference_px / np.asarray(self.image_size, dtype=np.float64)

    @property
    def flow_norm(self) -> NDArray[np.float64]:
        """Flow divided by the image size (the paper's normalised marker offsets)."""
        return self.flow_px / np.asarray(self.image_size, dtype=np.float64)


@dataclass(frozen=True)
class ArrowField:
    """Arrows of a 3D deformation / force field in the TCP frame of their arm.

    Attributes:
        start_tcp: (N, 3) arrow tails in metres, TCP frame.
        end_tcp: (N, 3) arrow heads in metres, TCP frame.
        heat: (N,) arrow length mapped to [0, 1] for colouring (1 = profile max length).
    """

    start_tcp: NDArray[np.float32]
    end_tcp: NDArray[np.float32]
    heat: NDArray[np.float32]

    @property
    def count(self) -> int:
        return int(self.start_tcp.shape[0])
