"""Incremental marker tracking against an unloaded reference frame.

Each frame is matched to the previous one, not to the reference, so markers can travel
well beyond half a pitch (the failure mode of matching straight to the reference). A
match is accepted only when it is mutual-nearest, inside a gate of a fraction of the
pitch and consistent with the neighbours' motion, so two markers never swap. A marker
that is briefly missing follows its neighbours and is flagged ``inferred``; a frame that
is dark or nearly empty is flagged invalid and leaves the track untouched.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from tactar.errors import GridMismatchError
from tactar.tactile._image import check_working_size, to_grey
from tactar.tactile._profile import SensorProfile
from tactar.tactile._types import MarkerFrame
from tactar.tactile.detect import DetectorConfig, MarkerDetector
from tactar.tactile.grid import Neighbourhood, neighbourhood, order_grid

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackerConfig:
    """Tracking gates (in marker pitches) and validity / re-zero rules.

    Attributes:
        grid: "profile" requires the reference to match the profile's rows x cols;
            "auto" takes whatever markers the reference frame shows.
        match_gate: largest frame-to-frame motion accepted for one marker.
        consistency_gate: largest difference between a marker's motion and its
            neighbours' mean motion in one frame.
        min_detected_fraction: fewer detections than this fraction of the markers
            makes the frame invalid.
        min_mean_grey: a darker mean grey level makes the frame invalid.
        auto_rezero_s: re-zero after the field has rested this long (None: never).
        rest_motion_px: frame-to-frame motion below which the field is at rest.
        rezero_max_flow_px: only drift smaller than this is re-zeroed, never a held contact.
    """

    grid: Literal["profile", "auto"] = "profile"
    match_gate: float = 0.45
    consistency_gate: float = 0.3
    min_detected_fraction: float = 0.3
    min_mean_grey: float = 15.0
    auto_rezero_s: float | None = 3.0
    rest_motion_px: float = 0.25
    rezero_max_flow_px: float = 1.5
    detector: DetectorConfig = field(default_factory=DetectorConfig)


class MarkerTracker:
    """Stateful tracker for one sensor. Not thread-safe: one tracker per pipeline thread."""

    def __init__(self, profile: SensorProfile, config: TrackerConfig | None = None) -> None:
        if profile.kind != "optical" or profile.markers is None:
            raise ValueError(f"sensor {profile.name} is not an optical marker sensor")
        self.profile = profile
        self.config = config or TrackerConfig()
        self.detector = MarkerDetector(profile, self.config.detector)
        pitch = profile.markers.pitch_px
        self._pitch = pitch
        self._gate2 = (self.config.match_gate * pitch) ** 2
        self._consistency2 = (self.config.consistency_gate * pitch) ** 2
        self._size = (profile.image_shape[1], profile.image_shape[0])
        self._reference: NDArray[np.float64] | None = None
        self._grid_rc: NDArray[np.intp] | None = None
        self._nbr: Neighbourhood | None = None
        self._W = np.zeros((0, 0))
        self._pos: NDArray[np.float64] | None = None
        self._rest_since_ns: int | None = None
        self._pending_rezero = False
        self.frames_seen = 0

    # -- state -----------------------------------------------------------------------
    @property
    def has_reference(self) -> bool:
        return self._reference is not None

    @property
    def reference_px(self) -> NDArray[np.float64] | None:
        return None if self._reference is None else self._reference.copy()

    @property
    def grid_index(self) -> NDArray[np.intp] | None:
        """(N, 2) [row, col] of each marker in the reference grid."""
        return None if self._grid_rc is None else self._grid_rc.copy()

    def reset_reference(self) -> None:
        """Re-zero: the next valid frame's marker positions become the reference D0.

        Marker identities (and their grid order) are kept.
        """
        self._pending_rezero = True

    def reinitialize(self) -> None:
        """Forget everything; the next frame is treated as a fresh unloaded reference."""
        self._reference = self._grid_rc = self._nbr = self._pos = None
        self._rest_since_ns = None
        self._pending_rezero = False

    # -- per frame -------------------------------------------------------------------
    def update(
        self, image: NDArray[np.uint8], *, time_ns: int | None = None, index: int | None = None
    ) -> MarkerFrame:
        """Track one working image (H, W[, C]) uint8; returns the frame's markers.

        Raises InputError for an image of the wrong size or channels, and
        GridMismatchError when the first (reference) frame does not show the grid.
        """
        grey = to_grey(image)
        check_working_size(grey, self.profile)
        t_ns = time.monotonic_ns() if time_ns is None else int(time_ns)
        idx = self.frames_seen if index is None else int(index)
        self.frames_seen += 1
        if self._reference is None:
            return self._initialise(grey, t_ns, idx)
        assert self._pos is not None
        if cv2.mean(grey)[0] < self.config.min_mean_grey:
            return self._invalid(t_ns, idx)
        detections = self.detector.detect(grey)
        n = self._pos.shape[0]
        if detections.shape[0] < self.config.min_detected_fraction * n:
            return self._invalid(t_ns, idx)
        previous = self._pos
        pos, valid = self._match(previous, detections)
        inferred = ~valid
        if inferred.any():
            pos = self._infer(pos, valid)
        self._pos = pos
        if self._pending_rezero:
            self._reference = pos.copy()
            self._pending_rezero = False
            self._rest_since_ns = None
        else:
            self._auto_rezero(previous, pos, valid, t_ns)
        return self._frame(t_ns, idx, valid, inferred, True)

    # -- internals -------------------------------------------------------------------
    def _initialise(self, grey: NDArray[np.uint8], t_ns: int, idx: int) -> MarkerFrame:
        if float(grey.mean()) < self.config.min_mean_grey:
            raise GridMismatchError("the reference frame is dark: is the sensor lit?")
        markers = self.profile.markers
        assert markers is not None
        detections = self.detector.detect(grey)
        rows: int | None
        cols: int | None
        if self.config.grid == "profile":
            rows, cols = markers.rows, markers.cols
        else:
            rows = cols = None
        reference, rc = order_grid(detections, rows=rows, cols=cols, pitch_px=self._pitch)
        self._reference = reference
        self._grid_rc = rc
        self._nbr = neighbourhood(reference, self._pitch)
        # dense (N, N) neighbour weights: a neighbour mean is then one small matrix product
        n = reference.shape[0]
        dense = np.zeros((n, n))
        np.add.at(
            dense,
            (np.repeat(np.arange(n), self._nbr.index.shape[1]), self._nbr.index.ravel()),
            self._nbr.weight.ravel(),
        )
        self._W = dense
        self._pos = reference.copy()
        n = reference.shape[0]
        return self._frame(t_ns, idx, np.ones(n, bool), np.zeros(n, bool), True)

    def _invalid(self, t_ns: int, idx: int) -> MarkerFrame:
        assert self._reference is not None
        n = self._reference.shape[0]
        self._rest_since_ns = None
        return self._frame(t_ns, idx, np.zeros(n, bool), np.zeros(n, bool), False)

    def _frame(
        self,
        t_ns: int,
        idx: int,
        valid: NDArray[np.bool_],
        inferred: NDArray[np.bool_],
        frame_valid: bool,
    ) -> MarkerFrame:
        assert self._reference is not None and self._pos is not None
        return MarkerFrame(
            time_ns=t_ns,
            index=idx,
            reference_px=self._reference.copy(),
            flow_px=self._pos - self._reference,
            valid=valid,
            inferred=inferred,
            frame_valid=frame_valid,
            image_size=self._size,
        )

    def _match(
        self, previous: NDArray[np.float64], detections: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        n = previous.shape[0]
        arange = np.arange(n)
        d2 = _squared_distances(previous, detections)
        nearest = np.argmin(d2, axis=1)
        nearest_back = np.argmin(d2, axis=0)
        ok = (nearest_back[nearest] == arange) & (d2[arange, nearest] < self._gate2)
        pos = previous.copy()
        pos[ok] = detections[nearest[ok]]
        motion = pos - previous
        ok = self._consistent(motion, ok)
        if ok.all():
            return pos, ok
        # second pass: predict the unmatched from their neighbours' motion this frame
        used = np.zeros(detections.shape[0], bool)
        used[nearest[ok]] = True
        free = np.flatnonzero(~used)
        todo = np.flatnonzero(~ok)
        if free.size:
            predicted = previous[todo] + self._neighbour_mean(motion, ok)[todo]
            e2 = _squared_distances(predicted, detections[free])
            near = np.argmin(e2, axis=1)
            back = np.argmin(e2, axis=0)
            hit = (back[near] == np.arange(todo.size)) & (
                e2[np.arange(todo.size), near] < self._gate2
            )
            pos[todo] = previous[todo]
            pos[todo[hit]] = detections[free[near[hit]]]
            motion = pos - previous
            newly = np.zeros(n, bool)
            newly[todo[hit]] = True
            ok = ok | (newly & self._consistent(motion, ok | newly))
        pos[~ok] = previous[~ok]
        return pos, ok

    def _neighbour_weights(self, known: NDArray[np.bool_]) -> tuple[NDArray, NDArray]:
        """(N, N) weights restricted to known neighbours, and their row sums."""
        w = self._W * known
        return w, w.sum(axis=1)

    def _neighbour_mean(
        self,
        values: NDArray[np.float64],
        known: NDArray[np.bool_],
        weights: tuple[NDArray, NDArray] | None = None,
    ) -> NDArray[np.float64]:
        """Inverse-distance mean of ``values`` over known neighbours; global mean if none."""
        w, total = weights if weights is not None else self._neighbour_weights(known)
        mean = w @ values
        lonely = total <= 0
        if not lonely.any():
            return mean / total[:, None]
        fallback = values[known].mean(axis=0) if known.any() else np.zeros(2)
        mean[lonely] = fallback
        total = np.where(lonely, 1.0, total)
        return mean / total[:, None]

    def _consistent(self, motion: NDArray[np.float64], ok: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Drop matches whose motion disagrees with the neighbours' (a wrong blob)."""
        weights = self._neighbour_weights(ok)
        expected = self._neighbour_mean(motion, ok, weights)
        support = np.count_nonzero(weights[0], axis=1)
        dev = motion - expected
        bad = ok & (support >= 2) & ((dev * dev).sum(axis=1) > self._consistency2)
        return ok & ~bad

    def _infer(self, pos: NDArray[np.float64], valid: NDArray[np.bool_]) -> NDArray[np.float64]:
        assert self._reference is not None
        flow = pos - self._reference
        inferred_flow = self._neighbour_mean(flow, valid)
        out = pos.copy()
        out[~valid] = self._reference[~valid] + inferred_flow[~valid]
        return out

    def _auto_rezero(
        self,
        previous: NDArray[np.float64],
        pos: NDArray[np.float64],
        valid: NDArray[np.bool_],
        t_ns: int,
    ) -> None:
        cfg = self.config
        if cfg.auto_rezero_s is None or not valid.any():
            return
        assert self._reference is not None
        motion = np.abs(pos[valid] - previous[valid]).max()
        if motion > cfg.rest_motion_px:
            self._rest_since_ns = None
            return
        if self._rest_since_ns is None:
            self._rest_since_ns = t_ns
            return
        if t_ns - self._rest_since_ns < cfg.auto_rezero_s * 1e9:
            return
        drift = np.abs(pos - self._reference).max()
        if 0.05 < drift <= cfg.rezero_max_flow_px:
            log.info("%s: re-zeroed %.2f px of drift after rest", self.profile.name, drift)
            self._reference = pos.copy()
        self._rest_since_ns = t_ns


def _squared_distances(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """(len(a), len(b)) squared distances between two point sets (N, 2), (M, 2)."""
    dx = a[:, 0:1] - b[:, 0]
    dy = a[:, 1:2] - b[:, 1]
    return dx * dx + dy * dy
