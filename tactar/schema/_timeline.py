"""Resampling streams onto one timeline by timestamp, with the gaps found on the way.

Every stream keeps all of its samples; the exporter picks, for each step of the output
timeline, the nearest sample (images, flags), interpolates between the two bracketing
samples (poses, wrench, flow), or holds the latest one (commands). Nothing is dropped
silently: a stream interval longer than ``gap_factor`` times its median period is
reported as a gap, with the timeline steps it covers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]


def timeline_ns(start_ns: int, end_ns: int, rate_hz: float) -> I64:
    """Steps ``start + k / rate`` up to ``end`` inclusive (int64 ns)."""
    if rate_hz <= 0:
        raise ValueError("rate_hz must be > 0")
    if end_ns < start_ns:
        return np.zeros(0, dtype=np.int64)
    period = 1e9 / rate_hz
    n = int(np.floor((end_ns - start_ns) / period + 1e-9)) + 1
    return start_ns + np.round(np.arange(n) * period).astype(np.int64)


def nearest_index(times: I64, query: I64) -> NDArray[np.intp]:
    """Index of the sample nearest each query time (ties go to the earlier one)."""
    right = np.clip(np.searchsorted(times, query, side="left"), 0, len(times) - 1)
    left = np.clip(right - 1, 0, len(times) - 1)
    use_left = np.abs(query - times[left]) <= np.abs(times[right] - query)
    return np.where(use_left, left, right)


def hold_index(times: I64, query: I64) -> NDArray[np.intp]:
    """Index of the latest sample at or before each query time; -1 before the first."""
    return np.searchsorted(times, query, side="right") - 1


def bracket(times: I64, query: I64) -> tuple[NDArray[np.intp], NDArray[np.intp], F64]:
    """(i0, i1, w): value = (1 - w) * v[i0] + w * v[i1]; clamped at both ends."""
    i1 = np.clip(np.searchsorted(times, query, side="right"), 0, len(times) - 1)
    i0 = np.clip(i1 - 1, 0, len(times) - 1)
    span = (times[i1] - times[i0]).astype(np.float64)
    w = np.where(span > 0, (query - times[i0]) / np.where(span > 0, span, 1.0), 0.0)
    return i0, i1, np.clip(w, 0.0, 1.0)


def interpolate(values: NDArray[np.floating], times: I64, query: I64) -> F64:
    """Linear interpolation of (T, ...) values at the query times."""
    i0, i1, w = bracket(times, query)
    v = np.asarray(values, dtype=np.float64)
    w = w.reshape((-1,) + (1,) * (v.ndim - 1))
    return (1.0 - w) * v[i0] + w * v[i1]


def interpolate_quat(quat_wxyz: F64, times: I64, query: I64) -> F64:
    """Normalised linear interpolation of unit quaternions (sign-aligned), (T, 4)."""
    i0, i1, w = bracket(times, query)
    q0, q1 = quat_wxyz[i0], quat_wxyz[i1].copy()
    q1[np.sum(q0 * q1, axis=1) < 0] *= -1.0
    q = (1.0 - w)[:, None] * q0 + w[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@dataclass(frozen=True)
class StreamGaps:
    """Gaps of one stream inside the exported window.

    Attributes:
        stream: e.g. ``camera/wrist``.
        samples: samples inside the window.
        median_period_s: typical sample spacing.
        gaps: intervals longer than ``gap_factor`` median periods.
        max_gap_s: the longest interval.
        steps_in_gaps: output steps that fall inside a gap (their value comes from a
            sample further away than usual).
    """

    stream: str
    samples: int
    median_period_s: float
    gaps: int
    max_gap_s: float
    steps_in_gaps: int


def stream_gaps(
    stream: str, times: I64, query: I64, *, gap_factor: float = 2.5, min_gap_s: float = 0.0
) -> StreamGaps:
    """Find intervals of ``times`` longer than ``gap_factor`` x its median period."""
    if len(query) == 0 or len(times) == 0:
        return StreamGaps(stream, len(times), 0.0, 0, 0.0, 0)
    lo, hi = int(query[0]), int(query[-1])
    a = max(int(np.searchsorted(times, lo, side="right")) - 1, 0)
    b = min(int(np.searchsorted(times, hi, side="left")) + 1, len(times))
    t = times[a:b]
    if len(t) < 2:
        return StreamGaps(stream, len(t), 0.0, 0, 0.0, 0)
    d = np.diff(t)
    median = float(np.median(d))
    limit = max(gap_factor * median, min_gap_s * 1e9)
    big = np.flatnonzero(d > limit)
    steps = 0
    for k in big:
        steps += int(np.count_nonzero((query > t[k]) & (query < t[k + 1])))
    return StreamGaps(
        stream=stream,
        samples=len(t),
        median_period_s=median * 1e-9,
        gaps=len(big),
        max_gap_s=float(d.max()) * 1e-9,
        steps_in_gaps=steps,
    )
