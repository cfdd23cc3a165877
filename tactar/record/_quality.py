"""The paper's data-quality measure: rolling standard deviation of the contact force.

The paper (user study) resamples the recorded force curve to the dataset rate and takes
the standard deviation over a sliding window of 10 steps; demonstrations with steadier
contact (TactAR feedback) show a lower rolling standard deviation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tactar.record._episode import Episode
from tactar.record._errors import BadRecordingError
from tactar.schema import interpolate, timeline_ns

CONTACT_N = 1.0


@dataclass(frozen=True)
class ForceStability:
    """Force curve of one arm and its rolling standard deviation.

    Attributes:
        arm: arm name.
        time_s: (T,) step times from the first step, s.
        force_n: (T,) contact force magnitude |f| of the TCP wrench, N.
        rolling_std_n: (T,) standard deviation over the last ``window`` steps (NaN for
            the first ``window - 1``).
        window: window length, steps.
        rate_hz: step rate.
        mean_std_n / p95_std_n / max_std_n: over the steps in contact (|f| >= 1 N), or
            over all steps when there is no contact.
        contact_fraction: share of steps in contact.
    """

    arm: str
    time_s: NDArray[np.float64]
    force_n: NDArray[np.float64]
    rolling_std_n: NDArray[np.float64]
    window: int
    rate_hz: float
    mean_std_n: float
    p95_std_n: float
    max_std_n: float
    contact_fraction: float


def rolling_std(x: NDArray[np.floating], window: int) -> NDArray[np.float64]:
    """Population standard deviation over trailing windows of ``window`` samples."""
    x = np.asarray(x, dtype=np.float64)
    out = np.full(x.shape, np.nan)
    if window < 2:
        raise ValueError("window must be >= 2")
    if len(x) < window:
        return out
    view = np.lib.stride_tricks.sliding_window_view(x, window)
    out[window - 1 :] = view.std(axis=1)
    return out


def force_stability(
    episode: Episode, arm: str | None = None, *, rate_hz: float = 24.0, window: int = 10
) -> ForceStability:
    """Rolling std of the contact force of ``arm`` (default: the first arm)."""
    if not episode.arms:
        raise BadRecordingError(f"{episode.path.name} has no arm state: no force to analyse")
    name = arm or sorted(episode.arms)[0]
    if name not in episode.arms:
        raise BadRecordingError(f"no arm {name!r}; arms: {', '.join(sorted(episode.arms))}")
    tr = episode.arms[name]
    q = timeline_ns(int(tr.time_ns[0]), int(tr.time_ns[-1]), rate_hz)
    if len(q) < 2:
        raise BadRecordingError(f"{episode.path.name} is too short for a force analysis")
    force = np.linalg.norm(interpolate(tr.wrench_tcp[:, :3], tr.time_ns, q), axis=1)
    rs = rolling_std(force, window)
    contact = force >= CONTACT_N
    sel = rs[contact & np.isfinite(rs)] if contact.any() else rs[np.isfinite(rs)]
    sel = sel if sel.size else np.zeros(1)
    return ForceStability(
        arm=name,
        time_s=(q - q[0]) * 1e-9,
        force_n=force,
        rolling_std_n=rs,
        window=window,
        rate_hz=rate_hz,
        mean_std_n=float(np.mean(sel)),
        p95_std_n=float(np.percentile(sel, 95)),
        max_std_n=float(np.max(sel)),
        contact_fraction=float(contact.mean()),
    )


def plot_force_stability(stability: ForceStability, path: str | Path, *, title: str = "") -> Path:
    """PNG: force curve (top) and its rolling standard deviation (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax1.plot(stability.time_s, stability.force_n, color="tab:blue", lw=1.2)
    ax1.set_ylabel("contact force |f| (N)")
    ax1.set_title(title or f"arm {stability.arm}")
    ax1.grid(alpha=0.3)
    ax2.plot(stability.time_s, stability.rolling_std_n, color="tab:red", lw=1.2)
    ax2.axhline(
        stability.mean_std_n,
        color="k",
        ls="--",
        lw=0.8,
        label=f"mean in contact {stability.mean_std_n:.2f} N",
    )
    ax2.set_ylabel(f"rolling std, {stability.window} steps (N)")
    ax2.set_xlabel(f"time (s), steps at {stability.rate_hz:g} Hz")
    ax2.legend(loc="upper right")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
