"""PCA embedding of the marker flow field (the paper's tactile representation).

Applying a fitted embedding needs only numpy: ``(flow.reshape(-1) - mean) @ components.T``.
Files are plain ``.npz`` (no pickle) with the sensor name and marker count, checked on
load so an embedding is never applied to the wrong sensor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tactar.errors import ConfigError, InputError

_PACKAGED = Path(__file__).with_name("data") / "pca"


@dataclass(frozen=True)
class TactilePCA:
    """A fitted embedding of (N, 2) pixel flow fields into ``d`` numbers.

    Attributes:
        sensor: profile name it was fitted for.
        mean: (2N,) mean flattened flow, [x0, y0, x1, y1, ...] in pixels.
        components: (d, 2N) orthonormal principal directions.
        explained_variance: (d,) variance (px^2) along each component.
        reconstruction_rmse_px: (K,) RMS per-marker reconstruction error of the fit data
            with 0..K-1 components (index k = k components).
    """

    sensor: str
    mean: NDArray[np.float64]
    components: NDArray[np.float64]
    explained_variance: NDArray[np.float64]
    reconstruction_rmse_px: NDArray[np.float64]

    @property
    def n_components(self) -> int:
        return int(self.components.shape[0])

    @property
    def marker_count(self) -> int:
        return int(self.mean.shape[0] // 2)

    def transform(self, flow_px: NDArray[np.floating]) -> NDArray[np.float64]:
        """(N, 2) -> (d,), or (T, N, 2) -> (T, d)."""
        flow = np.asarray(flow_px, dtype=np.float64)
        if flow.shape[-2:] != (self.marker_count, 2):
            raise InputError(
                f"PCA for {self.sensor} expects flow of shape (..., {self.marker_count}, 2), "
                f"got {flow.shape}"
            )
        flat = flow.reshape(*flow.shape[:-2], -1)
        return (flat - self.mean) @ self.components.T

    def inverse_transform(self, embedding: NDArray[np.floating]) -> NDArray[np.float64]:
        """(d,) -> (N, 2), or (T, d) -> (T, N, 2)."""
        z = np.asarray(embedding, dtype=np.float64)
        flat = z @ self.components + self.mean
        return flat.reshape(*z.shape[:-1], self.marker_count, 2)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(
            tmp,
            format_version=np.int64(1),
            sensor=np.str_(self.sensor),
            mean=self.mean,
            components=self.components,
            explained_variance=self.explained_variance,
            reconstruction_rmse_px=self.reconstruction_rmse_px,
        )
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> TactilePCA:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                pca = cls(
                    sensor=str(data["sensor"]),
                    mean=data["mean"].astype(np.float64),
                    components=data["components"].astype(np.float64),
                    explained_variance=data["explained_variance"].astype(np.float64),
                    reconstruction_rmse_px=data["reconstruction_rmse_px"].astype(np.float64),
                )
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"{path} is not a tactar PCA file: {exc}") from exc
        if pca.components.shape[1] != pca.mean.shape[0]:
            raise InputError(f"{path}: components and mean disagree in size")
        return pca


def fit_pca(flows: NDArray[np.floating], *, n_components: int = 15, sensor: str) -> TactilePCA:
    """Fit on flow fields (M, N, 2) pixels (frames pooled from any number of episodes)."""
    x = np.asarray(flows, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 2:
        raise InputError(f"flows must be (frames, markers, 2), got {x.shape}")
    m, n, _ = x.shape
    if m < 2:
        raise InputError("need at least 2 frames to fit a PCA")
    x = x[np.all(np.isfinite(x), axis=(1, 2))]
    flat = x.reshape(x.shape[0], -1)
    mean = flat.mean(axis=0)
    centred = flat - mean
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    d = min(n_components, vt.shape[0])
    variance = s**2 / max(centred.shape[0] - 1, 1)
    # residual energy after k components, per marker (sum over x, y), as RMS in px
    energy = s**2
    residual = np.concatenate([[energy.sum()], energy.sum() - np.cumsum(energy)])
    rmse = np.sqrt(np.maximum(residual, 0.0) / (centred.shape[0] * n))
    return TactilePCA(
        sensor=sensor,
        mean=mean,
        components=vt[:d],
        explained_variance=variance[:d],
        reconstruction_rmse_px=rmse[: max(d, min(40, rmse.shape[0] - 1)) + 1],
    )


def packaged_pca_path(sensor: str) -> Path:
    return _PACKAGED / f"{sensor}.npz"


def load_pca_for(sensor: str, *, search: Sequence[Path] = (Path("calibration/pca"),)) -> TactilePCA:
    """The user's fitted PCA for ``sensor`` if present, else the shipped simulated one."""
    for folder in search:
        candidate = Path(folder) / f"{sensor}.npz"
        if candidate.is_file():
            return TactilePCA.load(candidate)
    packaged = packaged_pca_path(sensor)
    if packaged.is_file():
        return TactilePCA.load(packaged)
    raise ConfigError(
        f"no PCA for sensor {sensor!r}: fit one with "
        f"`tactar pca fit INPUTS --sensor {sensor} --out calibration/pca/{sensor}.npz`"
    )


def plot_reconstruction(pca: TactilePCA, path: str | Path) -> Path:
    """PNG of reconstruction error and explained variance against component count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    k = np.arange(pca.reconstruction_rmse_px.shape[0])
    ax.plot(k, pca.reconstruction_rmse_px, marker="o", ms=3)
    ax.axvline(pca.n_components, color="grey", ls="--", lw=1, label=f"d = {pca.n_components}")
    ax.set_xlabel("components")
    ax.set_ylabel("RMS reconstruction error per marker [px]")
    ax.set_title(f"PCA of marker flow: {pca.sensor}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
