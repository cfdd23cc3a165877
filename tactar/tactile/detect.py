"""Dark marker dots on a bright gel -> sub-pixel centroids.

Black-hat morphology (closing minus image) estimates the local background at every
pixel, so uneven lighting and vignetting cancel; Otsu picks the threshold per frame with
a floor against noise; each blob's centre is the darkness-weighted centroid of a small
patch around it, which is unbiased for symmetric blurred dots.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from tactar.tactile._profile import SensorProfile


@dataclass(frozen=True)
class DetectorConfig:
    """Detection thresholds, relative to the profile's marker radius where possible.

    Attributes:
        min_contrast: darkness (grey levels) below which nothing counts as a marker.
        min_area_factor, max_area_factor: blob area limits as multiples of pi r^2.
        patch_radius_factor: half-size of the centroid patch as a multiple of r.
        background_kernel_factor: closing kernel size as a multiple of the dot diameter.
    """

    min_contrast: float = 14.0
    min_area_factor: float = 0.25
    max_area_factor: float = 5.0
    patch_radius_factor: float = 1.6
    background_kernel_factor: float = 1.8


class MarkerDetector:
    """Find marker centroids in a grey working image of one sensor profile."""

    def __init__(self, profile: SensorProfile, config: DetectorConfig | None = None) -> None:
        if profile.markers is None:
            raise ValueError(f"sensor {profile.name} has no markers to detect")
        self.profile = profile
        self.config = config or DetectorConfig()
        r = profile.markers.radius_px
        k = int(np.ceil(2 * r * self.config.background_kernel_factor)) | 1
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        area = np.pi * r * r
        self._min_area = max(3.0, self.config.min_area_factor * area)
        self._max_area = self.config.max_area_factor * area
        half = int(np.ceil(self.config.patch_radius_factor * r))
        offsets = np.arange(-half, half + 1, dtype=np.float32)
        dy, dx = np.meshgrid(offsets, offsets, indexing="ij")
        # one matrix product gives [sum w, sum w*dx, sum w*dy] for every patch
        self._moment_basis = np.stack([np.ones_like(dx), dx, dy], axis=-1).reshape(-1, 3)
        self._half = half
        self._patch_index: NDArray[np.intp] | None = None
        self._padded_width = -1
        self._downsample = 2 if r >= 3.0 else 1
        self.last_darkness: NDArray[np.uint8] | None = None

    def detect(self, grey: NDArray[np.uint8]) -> NDArray[np.float64]:
        """Marker centres (M, 2) pixel (x, y) in a grey (H, W) uint8 image, any order."""
        darkness = cast(
            "NDArray[np.uint8]", cv2.morphologyEx(grey, cv2.MORPH_BLACKHAT, self._kernel)
        )
        self.last_darkness = darkness
        # blobs are found at half resolution (4x fewer pixels, noise averaged away);
        # the sub-pixel centre comes from the full-resolution darkness in _refine
        f = self._downsample
        if f > 1:
            h, w = darkness.shape
            coarse_map = cv2.resize(darkness, (w // f, h // f), interpolation=cv2.INTER_AREA)
        else:
            coarse_map = darkness
        otsu, _ = cv2.threshold(coarse_map, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        threshold = max(float(otsu), self.config.min_contrast)
        _, mask = cv2.threshold(coarse_map, threshold, 255, cv2.THRESH_BINARY)
        # Grana's algorithm: 2.5x faster than the default here (no parallel split of a small image)
        count, _, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(
            mask, 8, cv2.CV_32S, cv2.CCL_GRANA
        )
        if count <= 1:
            return np.empty((0, 2))
        area = stats[1:, cv2.CC_STAT_AREA] * (f * f)
        keep = (area >= self._min_area) & (area <= self._max_area)
        coarse = centroids[1:][keep] * f + 0.5 * (f - 1)
        if coarse.shape[0] == 0:
            return np.empty((0, 2))
        return self._refine(darkness, coarse, 0.5 * threshold)

    def _refine(
        self, darkness: NDArray[np.uint8], coarse: NDArray[np.floating], floor: float
    ) -> NDArray[np.float64]:
        half = self._half
        # subtract the noise floor with saturation at 0 on the whole (small) image at once
        # a Python number is an OpenCV Scalar here; the stubs only list arrays
        above = cv2.subtract(darkness, round(floor))  # type: ignore[call-overload]
        padded = cv2.copyMakeBorder(above, half, half, half, half, cv2.BORDER_CONSTANT, value=0)
        pw = padded.shape[1]
        if self._padded_width != pw:
            k = 2 * half + 1
            rows, cols = np.divmod(np.arange(k * k), k)
            self._patch_index = (rows * pw + cols).astype(np.intp)
            self._padded_width = pw
        assert self._patch_index is not None
        cx = np.rint(coarse[:, 0]).astype(np.intp)
        cy = np.rint(coarse[:, 1]).astype(np.intp)
        # top-left of each patch in the padded image is (cy, cx) in original coordinates
        index = (cy * pw + cx)[:, None] + self._patch_index
        weights = padded.ravel().take(index).astype(np.float32)
        moments = weights @ self._moment_basis
        ok = moments[:, 0] > 0
        total = moments[ok, 0]
        x = moments[ok, 1] / total + cx[ok]
        y = moments[ok, 2] / total + cy[ok]
        return np.stack([x, y], axis=1).astype(np.float64)
