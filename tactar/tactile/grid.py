"""Order the reference markers into their grid and precompute neighbourhoods."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tactar.errors import GridMismatchError


def grid_angle(points: NDArray[np.float64]) -> float:
    """Dominant grid direction (rad, in [-pi/4, pi/4)) from nearest-neighbour vectors."""
    if points.shape[0] < 3:
        return 0.0
    d = points[:, None, :] - points[None, :, :]
    dist = np.einsum("ijk,ijk->ij", d, d)
    np.fill_diagonal(dist, np.inf)
    nearest = np.argmin(dist, axis=1)
    v = points[nearest] - points
    # fold directions by 90 degrees: angle * 4 on the unit circle
    a = 4.0 * np.arctan2(v[:, 1], v[:, 0])
    return float(np.arctan2(np.sin(a).sum(), np.cos(a).sum()) / 4.0)


def order_grid(
    points: NDArray[np.float64],
    *,
    rows: int | None,
    cols: int | None,
    pitch_px: float,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Sort markers row-major; returns (ordered points (N, 2), (N, 2) [row, col] indices).

    With ``rows``/``cols`` given, the points must form exactly that grid, else
    :class:`GridMismatchError` says what was found. With ``rows=None`` (auto) any
    row structure is accepted.
    """
    n = points.shape[0]
    if n == 0:
        raise GridMismatchError("no markers found in the reference frame")
    theta = grid_angle(points)
    c, s = np.cos(-theta), np.sin(-theta)
    rotated = points @ np.array([[c, -s], [s, c]]).T
    order_y = np.argsort(rotated[:, 1])
    gaps = np.diff(rotated[order_y, 1])
    if rows is not None:
        if cols is not None and n != rows * cols:
            raise GridMismatchError(
                f"found {n} markers in the reference frame, the profile expects "
                f"{rows}x{cols} = {rows * cols}; check the sensor profile, the crop, or "
                f"that the gel is unloaded and lit in frame 0 (or use grid auto)"
            )
        cuts = np.sort(np.argsort(gaps)[::-1][: rows - 1]) + 1
    else:
        cuts = np.flatnonzero(gaps > 0.5 * pitch_px) + 1
    row_members = np.split(order_y, cuts)
    ordered: list[NDArray[np.intp]] = []
    rc: list[tuple[int, int]] = []
    for r, members in enumerate(row_members):
        if cols is not None and members.shape[0] != cols:
            sizes = [m.shape[0] for m in row_members]
            raise GridMismatchError(
                f"reference markers do not form a {rows}x{cols} grid (row sizes {sizes})"
            )
        members = members[np.argsort(rotated[members, 0])]
        ordered.append(members)
        rc.extend((r, k) for k in range(members.shape[0]))
    index = np.concatenate(ordered)
    return points[index], np.asarray(rc, dtype=np.intp)


@dataclass(frozen=True)
class Neighbourhood:
    """For each marker the indices and weights of its reference neighbours.

    Attributes:
        index: (N, K) neighbour indices (padded with the marker itself, weight 0).
        weight: (N, K) inverse-distance weights, 0 for padding.
    """

    index: NDArray[np.intp]
    weight: NDArray[np.float64]


def neighbourhood(reference: NDArray[np.float64], pitch_px: float, k: int = 8) -> Neighbourhood:
    """Neighbours within 1.6 pitch (the 8-neighbourhood of a square grid)."""
    n = reference.shape[0]
    d = np.linalg.norm(reference[:, None, :] - reference[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    k = min(k, max(n - 1, 1))
    index = np.argsort(d, axis=1)[:, :k]
    dist = np.take_along_axis(d, index, axis=1)
    weight = np.where(dist <= 1.6 * pitch_px, 1.0 / np.maximum(dist, 1e-6), 0.0)
    index = np.where(weight > 0, index, np.arange(n)[:, None])
    return Neighbourhood(index=index, weight=weight)
