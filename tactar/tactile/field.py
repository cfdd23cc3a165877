"""3D deformation field and the arrows drawn at the TCP (paper appendix, TactAR details).

Optical sensors: ``V_t = [dx, dy, o_z]`` per marker on the gel surface, where ``o_z`` is a
small constant lift plus the local dilation (normal load spreads markers outwards, which
is hard to see in 2D, so it is shown as arrows sinking into the gel). Force sensors:
``V = [fx, fy, fz]`` scaled. Arrows in the TCP frame: ``start = D0``,
``end = D0 + s * V`` through the profile's mounting pose.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tactar.tactile._profile import SensorProfile
from tactar.tactile._types import ArrowField, MarkerFrame
from tactar.tactile.grid import Neighbourhood, neighbourhood


def gel_points_m(profile: SensorProfile, points_px: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pixel (x, y) -> gel-frame metres (x right, y down, origin at the image centre)."""
    assert profile.markers is not None
    height, width = profile.image_shape
    centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    return (points_px - centre) * (profile.markers.mm_per_px * 1e-3)


def local_dilation(
    reference_px: NDArray[np.float64], flow_px: NDArray[np.float64], nbr: Neighbourhood
) -> NDArray[np.float64]:
    """Per-marker divergence estimate: mean radial stretch towards the neighbours."""
    d = reference_px[nbr.index] - reference_px[:, None, :]  # (N, K, 2)
    du = flow_px[nbr.index] - flow_px[:, None, :]
    num = np.einsum("nkd,nkd->nk", d, du) * (nbr.weight > 0)
    den = np.einsum("nkd,nkd->nk", d, d) * (nbr.weight > 0)
    return num.sum(axis=1) / np.maximum(den.sum(axis=1), 1e-9)


def deformation_field(
    profile: SensorProfile,
    frame: MarkerFrame,
    *,
    baseline_px: NDArray[np.float64] | None = None,
    nbr: Neighbourhood | None = None,
) -> NDArray[np.float64]:
    """V_t (N, 3) in metres on the gel: tangential flow and the normal offset o_z.

    ``baseline_px`` (N, 2) is subtracted first (the display re-zero when the gripper
    is stably closed); the recorded flow is never changed.
    """
    assert profile.markers is not None
    flow = frame.flow_px if baseline_px is None else frame.flow_px - baseline_px
    if nbr is None:
        nbr = neighbourhood(frame.reference_px, profile.markers.pitch_px)
    scale = profile.markers.mm_per_px * 1e-3
    dilation = local_dilation(frame.reference_px, flow, nbr)
    pitch_m = profile.markers.pitch_px * scale
    o_z = -profile.display.divergence_gain * dilation * pitch_m
    field = np.empty((flow.shape[0], 3))
    field[:, :2] = flow * scale
    field[:, 2] = o_z
    return field


def heat_rgb(heat: ArrayLike) -> NDArray[np.float64]:
    """(N,) heat in [0, 1] -> (N, 3) RGB in [0, 1]: blue -> cyan -> green -> yellow -> red.

    The one colour map of the arrows: the page (``web/js/arrows.js`` ``lengthColor``), the
    desktop preview and the recorded Foxglove arrows all draw it (a test keeps the page's
    copy equal to this one).
    """
    x = np.clip(np.asarray(heat, dtype=np.float64).reshape(-1), 0.0, 1.0)
    r = np.where(x < 0.5, 0.1, np.where(x < 0.75, 0.1 + 3.6 * (x - 0.5), 1.0))
    g = np.where(x < 0.25, 0.35 + 2.6 * x, np.where(x < 0.75, 1.0, 1.0 - 3.6 * (x - 0.75)))
    b = np.where(x < 0.25, 1.0, np.where(x < 0.5, 1.0 - 3.6 * (x - 0.25), 0.1))
    return np.stack([r, g, b], axis=1)


def _heat(lengths: NDArray[np.float64], max_length_m: float) -> NDArray[np.float32]:
    return np.clip(lengths / max_length_m, 0.0, 1.0).astype(np.float32)


class MarkerArrows:
    """Arrow builder for one optical sensor: caches the neighbourhood and mount pose.

    The per-frame cost is a few small array operations (the live path calls this for
    every tactile frame); :func:`marker_arrows` is the one-shot convenience.
    """

    def __init__(self, profile: SensorProfile) -> None:
        if profile.markers is None:
            raise ValueError(f"sensor {profile.name} has no markers")
        self.profile = profile
        T = profile.mount.T_tcp_sensor
        self._R_T = T.rotation.T.copy()
        self._p = T.position.copy()
        self._nbr: Neighbourhood | None = None
        self._nbr_count = -1

    def neighbourhood(self, reference_px: NDArray[np.float64]) -> Neighbourhood:
        # the neighbour topology is fixed by the grid; recompute only when it changes size
        if self._nbr is None or self._nbr_count != reference_px.shape[0]:
            assert self.profile.markers is not None
            self._nbr = neighbourhood(reference_px, self.profile.markers.pitch_px)
            self._nbr_count = reference_px.shape[0]
        return self._nbr

    def __call__(
        self, frame: MarkerFrame, *, baseline_px: NDArray[np.float64] | None = None
    ) -> ArrowField:
        profile = self.profile
        display = profile.display
        nbr = self.neighbourhood(frame.reference_px)
        field = deformation_field(profile, frame, baseline_px=baseline_px, nbr=nbr)
        start_gel = np.empty((field.shape[0], 3))
        start_gel[:, :2] = gel_points_m(profile, frame.reference_px)
        start_gel[:, 2] = display.z_offset_m
        step = display.arrow_scale * field
        start = start_gel @ self._R_T + self._p
        end = start + step @ self._R_T
        return ArrowField(
            start_tcp=start.astype(np.float32),
            end_tcp=end.astype(np.float32),
            heat=_heat(np.sqrt(np.einsum("nd,nd->n", step, step)), display.max_length_m),
        )


def marker_arrows(
    profile: SensorProfile,
    frame: MarkerFrame,
    *,
    baseline_px: NDArray[np.float64] | None = None,
) -> ArrowField:
    """Arrows (one per marker) in the TCP frame for an optical sensor frame.

    For a stream of frames keep a :class:`MarkerArrows` instead (it caches).
    """
    return MarkerArrows(profile)(frame, baseline_px=baseline_px)


def wrench_arrows(profile: SensorProfile, wrench: NDArray[np.float64]) -> ArrowField:
    """Two arrows from the sensor origin: force (N -> m) and torque (N m -> m).

    ``wrench`` is (6,) [fx, fy, fz, tx, ty, tz] in the sensor frame.
    """
    assert profile.force is not None
    w = np.asarray(wrench, dtype=np.float64).reshape(6)
    if not np.all(np.isfinite(w)):
        raise ValueError("wrench must be finite")
    f = profile.force
    vectors = np.stack([w[:3] * f.force_scale_m_per_n, w[3:] * f.torque_scale_m_per_nm])
    lengths = np.linalg.norm(vectors, axis=1)
    too_long = lengths > f.max_length_m
    vectors[too_long] *= (f.max_length_m / lengths[too_long])[:, None]
    T = profile.mount.T_tcp_sensor
    start = np.repeat(T.position[None, :], 2, axis=0)
    end = start + T.apply_vector(vectors)
    return ArrowField(
        start_tcp=start.astype(np.float32),
        end_tcp=end.astype(np.float32),
        heat=_heat(np.minimum(lengths, f.max_length_m), f.max_length_m),
    )
