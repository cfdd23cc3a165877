"""3D deformation field and the arrows drawn at the TCP (paper appendix, TactAR details).

Optical sensors: ``V_t = [dx, dy, o_z]`` per marker on the gel surface, where ``o_z`` is a
small constant lift plus the local dilation (normal load spreads markers outwards, which
is hard to see in 2D, so it is shown as arrows sinking into the gel). Force sensors:
``V = [fx, fy, fz]`` scaled. Arrows in the TCP frame: ``start = D0``,
``end = D0 + s * V`` through the profile's mounting pose.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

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


def _heat(lengths: NDArray[np.float64], max_length_m: float) -> NDArray[np.float32]:
    return np.clip(lengths / max_length_m, 0.0, 1.0).astype(np.float32)


def marker_arrows(
    profile: SensorProfile,
    frame: MarkerFrame,
    *,
    baseline_px: NDArray[np.float64] | None = None,
    nbr: Neighbourhood | None = None,
) -> ArrowField:
    """Arrows (one per marker) in the TCP frame for an optical sensor frame."""
    field = deformation_field(profile, frame, baseline_px=baseline_px, nbr=nbr)
    display = profile.display
    start_gel = np.zeros((field.shape[0], 3))
    start_gel[:, :2] = gel_points_m(profile, frame.reference_px)
    start_gel[:, 2] = display.z_offset_m
    end_gel = start_gel + display.arrow_scale * field
    T = profile.mount.T_tcp_sensor
    lengths = np.linalg.norm(end_gel - start_gel, axis=1)
    return ArrowField(
        start_tcp=T.apply(start_gel).astype(np.float32),
        end_tcp=T.apply(end_gel).astype(np.float32),
        heat=_heat(lengths, display.max_length_m),
    )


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
