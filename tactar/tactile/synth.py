"""Synthetic optical tactile sensor: a marker-field model and a marker image renderer.

Three layers, each usable on its own:

* :func:`reference_grid`: the unloaded marker grid of a sensor profile, pixel (x, y).
* :class:`MarkerFieldModel`: how markers move under contact patches (FOTS-style Gaussian
  kernels for dilation, shear and twist), in the gel frame.
* :class:`TactileImageRenderer`: a GelSight-like image (bright, bluish, unevenly lit
  background, dark anti-aliased dots with exact sub-pixel centres, blur, noise).

:func:`synthetic_sequence` ties them together into short scripted episodes (press, shear,
twist, slide, random pokes) with ground-truth marker positions, for the marker tracker's
tests and benchmark; the simulator's tactile fingertips use the model and the renderer
directly, once per tactile frame.

Frames (``docs/conventions.md``): pixel coordinates are (x, y) = (column, row) with pixel
centres at integer coordinates. The gel frame here is in millimetres on the gel surface,
origin at the centre of the working image ``((W - 1) / 2, (H - 1) / 2)`` px, x to the image
right, y to the image bottom, z out of the gel towards the object; ``mm_per_px`` comes from
the profile. A positive twist is a right-handed rotation about gel z, from +x towards +y
(clockwise in the displayed image).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, TypedDict, get_args

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tactar.tactile._profile import ImageSpec, MarkerSpec, SensorProfile, load_profile

__all__ = [
    "Contact",
    "MarkerFieldModel",
    "SequenceKind",
    "SyntheticSequence",
    "TactileImageRenderer",
    "reference_grid",
    "synthetic_sequence",
]

SequenceKind = Literal["rest", "press", "shear", "twist", "poke", "slide"]

#: Defaults from the FOTS-style marker-motion model (notes/anchors.md), in mm on the gel.
_SIGMA_DILATE_MM = 1.0
_SIGMA_SHEAR_MM = 2.5
_SIGMA_TWIST_MM = 1.9
_DILATION_GAIN_PER_MM = 1.0
_MAX_TWIST_RAD = math.radians(50.0)

#: GelSight-like look: bright bluish background (BGR, 0..255), dark dots.
_BACKGROUND_BGR = (232.0, 208.0, 184.0)
_DOT_DARKNESS = 0.8
_DEGRADED_BLUR_SIGMA_PX = 1.0
_DEGRADED_NOISE_SIGMA = 7.0 / 255.0
_DEGRADED_LIGHTING = 0.5


# --------------------------------------------------------------------------------------
# profile helpers and validation


def _optical(profile: SensorProfile | str) -> tuple[SensorProfile, ImageSpec, MarkerSpec]:
    if isinstance(profile, str):
        profile = load_profile(profile)
    if not isinstance(profile, SensorProfile):
        raise ValueError(
            f"expected a SensorProfile or a profile name, got {type(profile).__name__}"
        )
    if profile.image is None or profile.markers is None:
        raise ValueError(
            f"sensor profile {profile.name!r} is a {profile.kind} sensor; a synthetic marker "
            f"image needs an optical profile with [image] and [markers] sections"
        )
    return profile, profile.image, profile.markers


def _points(name: str, points: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) as pixel (x, y), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return arr


def _per_marker(name: str, values: ArrayLike | None, n: int, dtype: type) -> NDArray | None:
    if values is None:
        return None
    arr: NDArray = np.asarray(values, dtype=dtype)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), one value per marker, got {arr.shape}")
    return arr


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(0 if rng is None else rng)


def _image_centre_px(image: ImageSpec) -> NDArray[np.float64]:
    return np.array([(image.width - 1) / 2.0, (image.height - 1) / 2.0])


# --------------------------------------------------------------------------------------
# reference grid


def reference_grid(
    profile: SensorProfile | str,
    *,
    rotation_rad: float = 0.0,
    offset_px: tuple[float, float] = (0.0, 0.0),
    jitter_px: float = 0.0,
    rng: np.random.Generator | int | None = None,
) -> NDArray[np.float64]:
    """Unloaded marker centres of ``profile``: (N, 2) float64 pixel (x, y).

    N = rows x cols, row-major (index ``r * cols + c``: c grows with +x, r with +y). The grid
    has the profile's pitch and is centred on the working-image centre
    ``((W - 1) / 2, (H - 1) / 2)``, then rotated by ``rotation_rad`` about that centre
    (from +x towards +y), shifted by ``offset_px`` and perturbed by i.i.d. Gaussian
    ``jitter_px`` per coordinate (a hand-made gel is never a perfect grid).

    ``rng`` is a Generator or a seed for the jitter; None means seed 0, so the grid is
    deterministic unless a Generator is passed.
    """
    _, image, markers = _optical(profile)
    if not (math.isfinite(jitter_px) and jitter_px >= 0.0):
        raise ValueError(f"jitter_px must be a finite value >= 0, got {jitter_px}")
    offset = np.asarray(offset_px, dtype=np.float64)
    if offset.shape != (2,):
        raise ValueError(f"offset_px must be (dx, dy) in px, got shape {offset.shape}")
    rows, cols, pitch = markers.rows, markers.cols, markers.pitch_px
    gx = (np.arange(cols) - (cols - 1) / 2.0) * pitch
    gy = (np.arange(rows) - (rows - 1) / 2.0) * pitch
    xx, yy = np.meshgrid(gx, gy)  # (rows, cols): row-major after ravel
    local = np.stack([xx.ravel(), yy.ravel()], axis=1)
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    rot = np.array([[c, -s], [s, c]])
    grid = local @ rot.T + _image_centre_px(image) + offset
    if jitter_px > 0.0:
        grid = grid + _rng(rng).normal(0.0, jitter_px, size=grid.shape)
    return grid


# --------------------------------------------------------------------------------------
# marker field model


@dataclass(frozen=True)
class Contact:
    """One contact patch on the gel, in the gel frame (mm, origin = image centre, x right,
    y down, z out of the gel).

    Attributes:
        center_mm: (x, y) centre of the patch on the gel surface, mm.
        depth_mm: indentation depth into the gel, mm (>= 0); drives dilation.
        shear_mm: (x, y) tangential displacement of the gel surface at the centre, mm.
        twist_rad: rotation of the gel surface at the centre about gel z, rad (from +x
            towards +y).
    """

    center_mm: tuple[float, float]
    depth_mm: float
    shear_mm: tuple[float, float] = (0.0, 0.0)
    twist_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("center_mm", "shear_mm"):
            value = tuple(float(v) for v in np.asarray(getattr(self, name), float).ravel())
            if len(value) != 2 or not all(math.isfinite(v) for v in value):
                raise ValueError(f"Contact.{name} must be two finite numbers (x, y) in mm")
            object.__setattr__(self, name, value)
        depth, twist = float(self.depth_mm), float(self.twist_rad)
        if not (math.isfinite(depth) and depth >= 0.0):
            raise ValueError(
                f"Contact.depth_mm must be finite and >= 0 (into the gel), got {depth}"
            )
        if not math.isfinite(twist):
            raise ValueError(f"Contact.twist_rad must be finite, got {twist}")
        object.__setattr__(self, "depth_mm", depth)
        object.__setattr__(self, "twist_rad", twist)


class MarkerFieldModel:
    """FOTS-style marker displacement field of a gel under contact patches.

    For contacts k at gel positions p_k (mm) and a marker at rest position x (mm):

        u(x) = sum_k [ a * depth_k * (x - p_k) * g_d
                       + s_k * g_s
                       + (R(theta_k * g_t) - I) (x - p_k) ],
        g_* = exp(-|x - p_k|^2 / (2 sigma_*^2)),

    i.e. dilation (radially outward, peak a * depth * 0.61 * sigma_d at |x - p| = sigma_d),
    translation by the shear (exactly s_k at p_k) and a rotation about p_k whose angle falls
    off from theta_k at the centre. The twist term is the finite-angle form of
    theta_k J (x - p_k) g_t (equal for small angles), so the central patch turns rigidly by
    theta_k. Twists are clipped to +-``max_twist_rad`` (contact torque saturates). Contacts
    superpose linearly. Positions and displacements at the API are pixels of the profile's
    working image; the model itself works in mm.

    The model is stateless and cheap (tens of microseconds for 63 markers); the
    ``*_arrays`` methods take plain arrays, with optional leading batch dimensions, for the
    simulator's per-frame call and for whole sequences at once.
    """

    def __init__(
        self,
        profile: SensorProfile | str,
        *,
        sigma_dilate_mm: float = _SIGMA_DILATE_MM,
        sigma_shear_mm: float = _SIGMA_SHEAR_MM,
        sigma_twist_mm: float = _SIGMA_TWIST_MM,
        dilation_gain: float = _DILATION_GAIN_PER_MM,
        max_twist_rad: float = _MAX_TWIST_RAD,
        dot_stretch: float = 0.5,
    ) -> None:
        """``dilation_gain`` is ``a`` in 1/mm: radial strain at the centre per mm of depth.
        ``dot_stretch`` in [0, 1]: how much of the gel's area change the printed dots follow
        (0 = rigid dots, 1 = dots stretch with the gel), see :meth:`radius_scale`.

        Raises ValueError for non-positive sigmas or a negative gain.
        """
        self.profile, image, markers = _optical(profile)
        for name, value in (
            ("sigma_dilate_mm", sigma_dilate_mm),
            ("sigma_shear_mm", sigma_shear_mm),
            ("sigma_twist_mm", sigma_twist_mm),
            ("max_twist_rad", max_twist_rad),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite value > 0, got {value}")
        if not (math.isfinite(dilation_gain) and dilation_gain >= 0.0):
            raise ValueError(
                f"dilation_gain must be a finite value >= 0 (1/mm), got {dilation_gain}"
            )
        self.sigma_dilate_mm = float(sigma_dilate_mm)
        self.sigma_shear_mm = float(sigma_shear_mm)
        self.sigma_twist_mm = float(sigma_twist_mm)
        if not (0.0 <= dot_stretch <= 1.0):
            raise ValueError(f"dot_stretch must be in [0, 1], got {dot_stretch}")
        self.dilation_gain = float(dilation_gain)
        self.dot_stretch = float(dot_stretch)
        self.max_twist_rad = float(max_twist_rad)
        self.mm_per_px = float(markers.mm_per_px)
        self._centre_px = _image_centre_px(image)
        self._kd = -0.5 / self.sigma_dilate_mm**2
        self._ks = -0.5 / self.sigma_shear_mm**2
        self._kt = -0.5 / self.sigma_twist_mm**2

    # frames -----------------------------------------------------------------------------

    def to_gel_mm(self, points_px: ArrayLike) -> NDArray[np.float64]:
        """Pixel (x, y) -> gel frame (x, y) in mm; any shape (..., 2)."""
        return (np.asarray(points_px, dtype=np.float64) - self._centre_px) * self.mm_per_px

    def to_pixel(self, points_mm: ArrayLike) -> NDArray[np.float64]:
        """Gel frame (x, y) in mm -> pixel (x, y); any shape (..., 2)."""
        return np.asarray(points_mm, dtype=np.float64) / self.mm_per_px + self._centre_px

    # displacement -----------------------------------------------------------------------

    def displacement_px(self, points_px: ArrayLike, contacts: Sequence[Contact]) -> NDArray:
        """(N, 2) pixel displacement of markers at rest positions ``points_px`` (N, 2) px.

        ``contacts`` may be empty (zero displacement).
        """
        points = _points("points_px", points_px)
        if len(contacts) == 0:
            return np.zeros_like(points)
        return self.displacement_px_arrays(points, **_stack_contacts(contacts))

    def displacement_px_arrays(
        self,
        points_px: ArrayLike,
        *,
        center_mm: ArrayLike,
        depth_mm: ArrayLike,
        shear_mm: ArrayLike | None = None,
        twist_rad: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Vectorised :meth:`displacement_px` on plain arrays (the per-frame fast path).

        Args:
            points_px: (N, 2) marker rest positions, pixel (x, y).
            center_mm: (..., K, 2) contact centres in the gel frame, mm.
            depth_mm: (..., K) indentation depths, mm (>= 0).
            shear_mm: (..., K, 2) surface shear at the centres, mm; None = no shear.
            twist_rad: (..., K) twist angles, rad; None = no twist.

        Returns:
            (..., N, 2) pixel displacements; the leading dimensions (e.g. time) broadcast.
        """
        points = _points("points_px", points_px)
        args = _contact_arrays(center_mm, depth_mm, shear_mm, twist_rad)
        return self._displacement_mm(self.to_gel_mm(points), *args) / self.mm_per_px

    def _displacement_mm(
        self,
        x_mm: NDArray[np.float64],
        center: NDArray[np.float64],
        depth: NDArray[np.float64],
        shear: NDArray[np.float64] | None,
        twist: NDArray[np.float64] | None,
    ) -> NDArray[np.float64]:
        """x_mm (N, 2); center (..., K, 2); depth/twist (..., K); shear (..., K, 2)."""
        d = x_mm[..., None, :, :] - center[..., :, None, :]  # (..., K, N, 2)
        dx, dy = d[..., 0], d[..., 1]
        r2 = dx * dx + dy * dy  # (..., K, N)
        dil = (self.dilation_gain * depth)[..., None] * np.exp(self._kd * r2)
        ux = dil * dx
        uy = dil * dy
        if twist is not None:
            theta = np.clip(twist, -self.max_twist_rad, self.max_twist_rad)
            phi = theta[..., None] * np.exp(self._kt * r2)
            cm1, sn = np.cos(phi) - 1.0, np.sin(phi)
            ux += cm1 * dx - sn * dy
            uy += sn * dx + cm1 * dy
        if shear is not None:
            gs = np.exp(self._ks * r2)
            ux += shear[..., :, None, 0] * gs
            uy += shear[..., :, None, 1] * gs
        return np.stack([ux.sum(axis=-2), uy.sum(axis=-2)], axis=-1)

    # dot size ---------------------------------------------------------------------------

    def radius_scale(self, points_px: ArrayLike, contacts: Sequence[Contact]) -> NDArray:
        """(N,) growth factor of printed dots at rest positions ``points_px`` (N, 2) px.

        ``det(I + du/dx) ** (dot_stretch / 2)``: a printed dot follows part of the local area
        change of the gel surface (above 1 under dilation, below 1 where the gel is
        compressed, e.g. ahead of a shear), clipped to [0.6, 1.6].
        """
        points = _points("points_px", points_px)
        if len(contacts) == 0:
            return np.ones(points.shape[0])
        return self.radius_scale_arrays(points, **_stack_contacts(contacts))

    def radius_scale_arrays(
        self,
        points_px: ArrayLike,
        *,
        center_mm: ArrayLike,
        depth_mm: ArrayLike,
        shear_mm: ArrayLike | None = None,
        twist_rad: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Vectorised :meth:`radius_scale`; arguments as :meth:`displacement_px_arrays`,
        returns (..., N)."""
        points = _points("points_px", points_px)
        args = _contact_arrays(center_mm, depth_mm, shear_mm, twist_rad)
        x = self.to_gel_mm(points)
        h = 1e-3  # mm; central differences, error ~h^2 / sigma^2
        ex, ey = np.array([h, 0.0]), np.array([0.0, h])
        probes = np.concatenate([x + ex, x - ex, x + ey, x - ey])
        u = self._displacement_mm(probes, *args)
        n = x.shape[0]
        du_dx = (u[..., 0:n, :] - u[..., n : 2 * n, :]) / (2 * h)
        du_dy = (u[..., 2 * n : 3 * n, :] - u[..., 3 * n :, :]) / (2 * h)
        det = (1.0 + du_dx[..., 0]) * (1.0 + du_dy[..., 1]) - du_dx[..., 1] * du_dy[..., 0]
        scale = np.clip(det, 0.05, None) ** (0.5 * self.dot_stretch)
        return np.clip(scale, 0.6, 1.6)


def _stack_contacts(contacts: Sequence[Contact]) -> dict[str, NDArray[np.float64]]:
    for c in contacts:
        if not isinstance(c, Contact):
            raise ValueError(f"contacts must be Contact objects, got {type(c).__name__}")
    return {
        "center_mm": np.array([c.center_mm for c in contacts], dtype=np.float64),
        "depth_mm": np.array([c.depth_mm for c in contacts], dtype=np.float64),
        "shear_mm": np.array([c.shear_mm for c in contacts], dtype=np.float64),
        "twist_rad": np.array([c.twist_rad for c in contacts], dtype=np.float64),
    }


def _contact_arrays(
    center_mm: ArrayLike,
    depth_mm: ArrayLike,
    shear_mm: ArrayLike | None,
    twist_rad: ArrayLike | None,
) -> tuple[NDArray, NDArray, NDArray | None, NDArray | None]:
    center = np.asarray(center_mm, dtype=np.float64)
    if center.ndim < 2 or center.shape[-1] != 2:
        raise ValueError(f"center_mm must have shape (..., K, 2) in mm, got {center.shape}")
    batch = center.shape[:-1]  # (..., K)
    depth = np.asarray(depth_mm, dtype=np.float64)
    if depth.shape != batch:
        raise ValueError(f"depth_mm must have shape {batch} to match center_mm, got {depth.shape}")
    if np.any(depth < 0.0):
        raise ValueError("depth_mm must be >= 0 (indentation into the gel)")
    shear = None if shear_mm is None else np.asarray(shear_mm, dtype=np.float64)
    if shear is not None and shear.shape != center.shape:
        raise ValueError(
            f"shear_mm must have shape {center.shape} like center_mm, got {shear.shape}"
        )
    twist = None if twist_rad is None else np.asarray(twist_rad, dtype=np.float64)
    if twist is not None and twist.shape != batch:
        raise ValueError(f"twist_rad must have shape {batch} to match center_mm, got {twist.shape}")
    for name, arr in (
        ("center_mm", center),
        ("depth_mm", depth),
        ("shear_mm", shear),
        ("twist_rad", twist),
    ):
        if arr is not None and not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite (found NaN or inf)")
    return center, depth, shear, twist


# --------------------------------------------------------------------------------------
# image renderer


def _disc_coverage(
    ax: NDArray[np.float32], ay: NDArray[np.float32], radii: NDArray[np.float64]
) -> NDArray[np.float32]:
    """Fraction of each unit pixel inside a disc: (M, P, P) float32.

    ``ax``, ``ay``: |pixel centre - disc centre| per axis, broadcasting to (M, P, P); radii
    (M,). The disc edge is taken as straight across each pixel, at the radial distance
    ``r - d`` from its centre and perpendicular to the radial direction; the covered
    fraction of the square is then exact: the CDF of the projection of a uniform point of
    the square on the edge normal (a trapezoid of widths a = min(|n_x|, |n_y|) and
    b = max(|n_x|, |n_y|)). Axis-aligned edges reduce to ``clip(r - d + 0.5, 0, 1)``. The
    straight-edge model overestimates a disc's area by pi / 12 px^2 (whatever its radius),
    which the effective radius sqrt(r^2 - 1/12) removes.
    """
    d = np.sqrt(ax * ax + ay * ay)
    inv = np.float32(1.0) / np.maximum(d, np.float32(1e-6))
    a = np.minimum(ax, ay) * inv
    b = np.where(d < 1e-6, np.float32(1.0), np.maximum(ax, ay) * inv)
    r_eff = np.sqrt(np.maximum(radii * radii - 1.0 / 12.0, 0.01)).astype(np.float32)
    t = r_eff[:, None, None] - d  # signed distance of the edge beyond the pixel centre
    lo, hi = (b - a) * np.float32(0.5), (a + b) * np.float32(0.5)
    den = np.maximum(np.float32(2.0) * a * b, np.float32(1e-12))
    inside = np.float32(1.0) - np.square(np.maximum(hi - t, np.float32(0.0))) / den
    outside = np.square(np.maximum(t + hi, np.float32(0.0))) / den
    across = np.float32(0.5) + t / b
    return np.where(t > lo, inside, np.where(t < -lo, outside, across))


class TactileImageRenderer:
    """Renders marker images of an optical tactile sensor: (H, W, 3) uint8 BGR.

    Dots are anti-aliased discs with the analytic coverage ``clip(r - dist + 0.5, 0, 1)`` of
    each pixel centre, so the intensity-weighted centroid of a dot on a clean image is its
    true sub-pixel centre. The image is ``background * lighting * (1 - dot_darkness *
    coverage)``, blurred, plus Gaussian noise. Dots overlapping the border are drawn as far
    as they fall inside the image.

    Noise comes from a small bank of precomputed noise fields, cropped at a random offset
    per frame (drawing fresh Gaussian noise for a full frame would cost more than the rest
    of the render). Deterministic given ``seed``: the n-th render of a renderer is the same
    for the same seed and inputs.
    """

    def __init__(
        self,
        profile: SensorProfile | str,
        *,
        seed: int = 0,
        blur_sigma_px: float = 0.0,
        noise_sigma: float = 0.0,
        uneven_lighting: float = 0.0,
        background: tuple[float, float, float] = _BACKGROUND_BGR,
        dot_darkness: float = _DOT_DARKNESS,
        radius_px: float | None = None,
    ) -> None:
        """
        Args:
            profile: optical sensor profile (or its name); gives image size and dot radius.
            seed: seed of the lighting pattern and of the noise.
            blur_sigma_px: Gaussian blur (optics, focus) in px; 0 = none.
            noise_sigma: additive Gaussian noise, fraction of full scale (7/255 is a
                typical webcam); 0 = none.
            uneven_lighting: strength in [0, 1] of a smooth vignette plus a per-channel
                linear gradient (LEDs on the sides); 0 = flat background.
            background: background colour BGR in 0..255 (default: bright, bluish).
            dot_darkness: fraction of the background a fully covered pixel loses, (0, 1].
            radius_px: dot radius; default the profile's ``markers.radius_px``.
        """
        self.profile, image, markers = _optical(profile)
        self.height, self.width = image.height, image.width
        self.radius_px = float(markers.radius_px if radius_px is None else radius_px)
        checks = (
            ("blur_sigma_px", blur_sigma_px, 0.0, 50.0),
            ("noise_sigma", noise_sigma, 0.0, 1.0),
            ("uneven_lighting", uneven_lighting, 0.0, 1.0),
            ("dot_darkness", dot_darkness, 0.0, 1.0),
        )
        for name, value, lo, hi in checks:
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
        if not (math.isfinite(self.radius_px) and self.radius_px > 0.0):
            raise ValueError(f"radius_px must be > 0, got {self.radius_px}")
        bg = np.asarray(background, dtype=np.float64)
        if bg.shape != (3,) or np.any(bg < 0.0) or np.any(bg > 255.0):
            raise ValueError(f"background must be a BGR triple in 0..255, got {background!r}")
        self.blur_sigma_px = float(blur_sigma_px)
        self.noise_sigma = float(noise_sigma)
        self.dot_darkness = float(dot_darkness)
        self._rng = np.random.default_rng(seed)
        self._background = self._lit_background(bg, float(uneven_lighting))
        self._noise_bank = self._make_noise_bank()
        self._pad = 0
        self._mask = np.zeros((0, 0), np.float32)
        self._blurred = self._mask
        # per-frame work buffers, reused (a fresh 1 MB array per frame costs page faults)
        self._shade = np.empty((self.height, self.width), np.float32)
        self._shade3 = np.empty((self.height, self.width, 3), np.float32)
        self._image = np.empty((self.height, self.width, 3), np.float32)

    def _lit_background(self, bg: NDArray[np.float64], strength: float) -> NDArray[np.float32]:
        h, w = self.height, self.width
        xn = (np.arange(w) - (w - 1) / 2.0) / (w / 2.0)  # [-1, 1]
        yn = (np.arange(h) - (h - 1) / 2.0) / (h / 2.0)
        xx, yy = np.meshgrid(xn, yn)
        vignette = 1.0 - 0.6 * strength * (xx**2 + yy**2) / 2.0
        angles = self._rng.uniform(0.0, 2.0 * math.pi, size=3)
        out = np.empty((h, w, 3), np.float32)
        for ch in range(3):
            gradient = 1.0 + 0.4 * strength * (
                math.cos(angles[ch]) * xx + math.sin(angles[ch]) * yy
            )
            out[..., ch] = bg[ch] * np.clip(vignette * gradient, 0.0, None)
        return out

    def _make_noise_bank(self) -> list[NDArray[np.float32]]:
        if self.noise_sigma == 0.0:
            return []
        shape = (self.height + 32, self.width + 32, 3)
        scale = np.float32(self.noise_sigma * 255.0)
        return [self._rng.standard_normal(shape, dtype=np.float32) * scale for _ in range(3)]

    def _mask_buffer(self, half: int) -> NDArray[np.float32]:
        """Zeroed coverage buffer padded by 2 * half on every side (reused across frames)."""
        if half > self._pad // 2:
            self._pad = 2 * half
            self._mask = np.zeros(
                (self.height + 2 * self._pad, self.width + 2 * self._pad), np.float32
            )
            self._blurred = np.empty_like(self._mask)
        else:
            self._mask.fill(0.0)
        return self._mask

    def coverage(
        self,
        positions_px: ArrayLike,
        *,
        visible: ArrayLike | None = None,
        radius_scale: ArrayLike | None = None,
    ) -> NDArray[np.float32]:
        """(H, W) float32 dot coverage in [0, 1] (1 = inside a dot), before any shading.

        Arguments as :meth:`render`. Returns a view into a buffer reused by the next call.
        """
        pos = _points("positions_px", positions_px)
        n = pos.shape[0]
        vis = _per_marker("visible", visible, n, bool)
        scale = _per_marker("radius_scale", radius_scale, n, np.float64)
        if scale is not None and not (np.all(np.isfinite(scale)) and np.all(scale > 0.0)):
            raise ValueError("radius_scale must be finite and > 0")
        radii = np.full(n, self.radius_px) if scale is None else self.radius_px * scale
        half = math.ceil(float(radii.max(initial=self.radius_px)) + 1.0)
        mask = self._mask_buffer(half)
        pad = self._pad
        ix = np.rint(pos[:, 0]).astype(np.int64)
        iy = np.rint(pos[:, 1]).astype(np.int64)
        keep = (ix >= -half) & (ix <= self.width - 1 + half)
        keep &= (iy >= -half) & (iy <= self.height - 1 + half)
        if vis is not None:
            keep &= vis
        if np.any(keep):
            self._splat(mask, pos[keep], ix[keep] - half, iy[keep] - half, radii[keep], half, pad)
        return mask[pad : pad + self.height, pad : pad + self.width]

    @staticmethod
    def _splat(
        mask: NDArray[np.float32],
        pos: NDArray[np.float64],
        x0: NDArray[np.int64],
        y0: NDArray[np.int64],
        radii: NDArray[np.float64],
        half: int,
        pad: int,
    ) -> None:
        """Max-accumulate each dot's coverage on its (2 half + 1)^2 patch into ``mask``."""
        k = np.arange(2 * half + 1)
        dx = (x0[:, None] + k - pos[:, 0:1]).astype(np.float32)  # (M, P) pixel - centre
        dy = (y0[:, None] + k - pos[:, 1:2]).astype(np.float32)
        cov = _disc_coverage(np.abs(dx)[:, None, :], np.abs(dy)[:, :, None], radii)
        width = mask.shape[1]
        rows = (y0 + pad)[:, None, None] + k[None, :, None]
        cols = (x0 + pad)[:, None, None] + k[None, None, :]
        np.maximum.at(mask.reshape(-1), (rows * width + cols).reshape(-1), cov.reshape(-1))

    def render(
        self,
        positions_px: ArrayLike,
        *,
        visible: ArrayLike | None = None,
        radius_scale: ArrayLike | None = None,
        out: NDArray[np.uint8] | None = None,
    ) -> NDArray[np.uint8]:
        """Image of dots at ``positions_px``: (H, W, 3) uint8 BGR.

        Args:
            positions_px: (N, 2) dot centres, pixel (x, y); any N, anywhere (dots outside
                the image are simply not seen).
            visible: (N,) bool; False = dot not drawn (occluded, detection dropout).
            radius_scale: (N,) factor on the dot radius (> 0), e.g.
                :meth:`MarkerFieldModel.radius_scale`.
            out: optional (H, W, 3) uint8 array to write into (and return).
        """
        if out is not None and (out.shape != (self.height, self.width, 3) or out.dtype != np.uint8):
            raise ValueError(
                f"out must be a ({self.height}, {self.width}, 3) uint8 array, got "
                f"{out.shape} {out.dtype}"
            )
        self.coverage(positions_px, visible=visible, radius_scale=radius_scale)
        pad, h, w = self._pad, self.height, self.width
        if self.blur_sigma_px > 0.0:
            # blur the padded buffer so dots just outside the border bleed in correctly
            cv2.GaussianBlur(self._mask, (0, 0), self.blur_sigma_px, dst=self._blurred)
            cov = self._blurred[pad : pad + h, pad : pad + w]
        else:
            cov = self._mask[pad : pad + h, pad : pad + w]
        shade, shade3, img = self._shade, self._shade3, self._image
        np.multiply(cov, np.float32(-self.dot_darkness), out=shade)
        shade += np.float32(1.0)  # 1 - dot_darkness * coverage
        cv2.cvtColor(shade, cv2.COLOR_GRAY2BGR, dst=shade3)
        cv2.multiply(self._background, shade3, dst=img)
        if self._noise_bank:
            bank = self._noise_bank[int(self._rng.integers(len(self._noise_bank)))]
            oy, ox = (int(v) for v in self._rng.integers(0, 33, size=2))
            cv2.add(img, bank[oy : oy + h, ox : ox + w], dst=img)
            cv2.max(img, 0.0, dst=img)
        if out is None:
            out = np.empty((h, w, 3), np.uint8)
        cv2.convertScaleAbs(img, dst=out)  # rounds and saturates to 0..255
        return out


# --------------------------------------------------------------------------------------
# scripted sequences


@dataclass(frozen=True, eq=False)
class SyntheticSequence:
    """A synthetic tactile episode with ground truth.

    Attributes:
        images: (T, H, W, 3) uint8 BGR frames.
        positions: (T, N, 2) float64 true marker centres, pixel (x, y); ``positions[0]`` is
            ``reference``. Hidden markers still have their true position.
        reference: (N, 2) float64 unloaded marker centres (frame 0), pixel (x, y).
        visible: (T, N) bool; False where a marker was not drawn (dropout).
        contacts: per frame, the active contacts (gel frame, mm) that produced the
            positions; empty for unloaded frames.
    """

    images: NDArray[np.uint8]
    positions: NDArray[np.float64]
    reference: NDArray[np.float64]
    visible: NDArray[np.bool_]
    contacts: tuple[tuple[Contact, ...], ...] = field(default=())

    @property
    def flow(self) -> NDArray[np.float64]:
        """(T, N, 2) true marker flow, position minus reference, px."""
        return self.positions - self.reference


_DEFAULT_AMPLITUDE: dict[str, float] = {
    "rest": 0.0,
    "press": 1.5,  # depth, mm
    "shear": 1.5,  # shear, marker pitches
    "twist": math.radians(30.0),  # rad
    "poke": 1.0,  # scale of the random pokes
    "slide": 1.0,  # depth, mm
}


def _ramp(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Smooth 0 -> 1 on t in [0, 1] (zero slope at both ends)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(t, 0.0, 1.0))


def synthetic_sequence(
    profile: SensorProfile | str,
    kind: SequenceKind,
    *,
    n_frames: int = 40,
    amplitude: float | None = None,
    seed: int = 0,
    degraded: bool = False,
    dropout: float = 0.0,
    center_mm: tuple[float, float] = (0.0, 0.0),
    direction_rad: float | None = None,
    grid_rotation_rad: float = 0.0,
    grid_jitter_px: float = 0.0,
    model: MarkerFieldModel | None = None,
    renderer: TactileImageRenderer | None = None,
) -> SyntheticSequence:
    """A scripted tactile episode at the sensor's frame rate; frame 0 is always unloaded.

    Kinds and what ``amplitude`` means (default in brackets):

    * ``rest``: no contact (only noise changes); amplitude unused.
    * ``press``: a contact at ``center_mm`` whose depth ramps 0 -> amplitude mm [1.5]:
      dilation, dots grow slightly.
    * ``shear``: pure shear at ``center_mm`` ramping 0 -> amplitude marker pitches [1.5]
      along ``direction_rad``: markers near the contact move up to amplitude * pitch,
      Gaussian falloff (sigma_shear) far away.
    * ``twist``: pure twist about ``center_mm`` ramping 0 -> amplitude rad [30 deg]: the
      central patch turns rigidly.
    * ``slide``: a contact of depth amplitude mm [1.0] travelling 4 pitches through
      ``center_mm`` along ``direction_rad``, dragging the surface by 0.3 pitch; it presses
      in over the first quarter and lifts off over the last quarter.
    * ``poke``: back-to-back random pokes (position over the grid, depth up to
      1.5 * amplitude mm, shear up to amplitude pitch, twist up to 0.35 * amplitude rad),
      each switched on and off smoothly over 14..30 frames: material for fitting a PCA.

    Loads ramp smoothly (cosine), so with the defaults frame-to-frame motion stays well
    under half a pitch (a 25 fps sensor), and reference-based matching is not enough for
    the large shears.

    Args:
        profile: optical sensor profile or its name.
        kind: one of the kinds above.
        n_frames: T >= 1.
        amplitude: see above; None = the kind's default.
        seed: seeds everything random (direction, pokes, dropout, lighting, noise).
        degraded: render like a real sensor: blur 1 px, noise 7/255, uneven lighting.
            Ignored when ``renderer`` is given.
        dropout: fraction in [0, 1) of markers hidden in every frame after frame 0; each
            hidden marker stays hidden for 2..5 consecutive frames.
        center_mm: contact centre for press/shear/twist/slide, gel frame mm.
        direction_rad: shear / slide direction in the gel frame (from +x towards +y);
            None = random from ``seed``.
        grid_rotation_rad, grid_jitter_px: passed to :func:`reference_grid` (jitter seeded).
        model: the field model (default: ``MarkerFieldModel(profile)``).
        renderer: the renderer (default: a fresh one seeded from ``seed``).
    """
    profile, image, markers = _optical(profile)
    if kind not in _DEFAULT_AMPLITUDE:
        raise ValueError(
            f"unknown kind {kind!r}; expected one of {', '.join(get_args(SequenceKind))}"
        )
    if not (isinstance(n_frames, int | np.integer) and n_frames >= 1):
        raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
    if not (0.0 <= dropout < 1.0):
        raise ValueError(f"dropout must be in [0, 1), got {dropout}")
    amp = _DEFAULT_AMPLITUDE[kind] if amplitude is None else float(amplitude)
    if not math.isfinite(amp) or (kind in ("press", "slide", "poke") and amp < 0.0):
        raise ValueError(f"amplitude for {kind!r} must be finite (and >= 0 for depths), got {amp}")
    centre = np.asarray(center_mm, dtype=np.float64)
    if centre.shape != (2,) or not np.all(np.isfinite(centre)):
        raise ValueError(f"center_mm must be (x, y) in mm, got {center_mm!r}")
    seeds = np.random.SeedSequence(seed).spawn(4)
    rng_load, rng_drop = np.random.default_rng(seeds[0]), np.random.default_rng(seeds[1])
    if model is None:
        model = MarkerFieldModel(profile)
    if renderer is None:
        renderer = TactileImageRenderer(
            profile,
            seed=int(seeds[2].generate_state(1)[0]),
            **(_degraded_options() if degraded else {}),
        )
    if (renderer.height, renderer.width) != (image.height, image.width):
        raise ValueError("renderer image size does not match the profile's working image")
    reference = reference_grid(
        profile,
        rotation_rad=grid_rotation_rad,
        jitter_px=grid_jitter_px,
        rng=np.random.default_rng(seeds[3]),
    )
    if direction_rad is None:
        direction_rad = float(rng_load.uniform(0.0, 2.0 * math.pi))
    direction = np.array([math.cos(direction_rad), math.sin(direction_rad)])
    pitch_mm = markers.pitch_px * markers.mm_per_px
    script = _SCRIPTS[kind]
    center, depth, shear, twist = script(
        n_frames, amp, centre, direction, pitch_mm, rng_load, reference=model.to_gel_mm(reference)
    )
    positions = reference + model.displacement_px_arrays(
        reference, center_mm=center, depth_mm=depth, shear_mm=shear, twist_rad=twist
    )
    positions[0] = reference  # exactly, whatever the script's frame 0
    scales = model.radius_scale_arrays(
        reference, center_mm=center, depth_mm=depth, shear_mm=shear, twist_rad=twist
    )
    visible = _dropout_mask(n_frames, reference.shape[0], dropout, rng_drop)
    images = np.empty((n_frames, image.height, image.width, 3), np.uint8)
    for t in range(n_frames):
        renderer.render(positions[t], visible=visible[t], radius_scale=scales[t], out=images[t])
    contacts = tuple(
        tuple(
            Contact(tuple(center[t, k]), float(depth[t, k]), tuple(shear[t, k]), float(twist[t, k]))
            for k in range(center.shape[1])
            if depth[t, k] > 0.0 or np.any(shear[t, k] != 0.0) or twist[t, k] != 0.0
        )
        for t in range(n_frames)
    )
    return SyntheticSequence(images, positions, reference, visible, contacts)


class _RenderOptions(TypedDict, total=False):
    blur_sigma_px: float
    noise_sigma: float
    uneven_lighting: float


def _degraded_options() -> _RenderOptions:
    return {
        "blur_sigma_px": _DEGRADED_BLUR_SIGMA_PX,
        "noise_sigma": _DEGRADED_NOISE_SIGMA,
        "uneven_lighting": _DEGRADED_LIGHTING,
    }


_Script = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _one_contact(n: int) -> _Script:
    """Zeroed (T, 1, ...) contact arrays: center, depth, shear, twist."""
    return np.zeros((n, 1, 2)), np.zeros((n, 1)), np.zeros((n, 1, 2)), np.zeros((n, 1))


def _phase(n: int) -> NDArray[np.float64]:
    return np.arange(n) / max(n - 1, 1)


def _script_rest(n: int, amp: float, centre, direction, pitch_mm, rng, **_) -> _Script:
    return _one_contact(n)


def _script_press(n: int, amp: float, centre, direction, pitch_mm, rng, **_) -> _Script:
    c, d, s, w = _one_contact(n)
    c[:] = centre
    d[:, 0] = amp * _ramp(_phase(n))
    return c, d, s, w


def _script_shear(n: int, amp: float, centre, direction, pitch_mm, rng, **_) -> _Script:
    c, d, s, w = _one_contact(n)
    c[:] = centre
    s[:, 0] = (amp * pitch_mm * _ramp(_phase(n)))[:, None] * direction
    return c, d, s, w


def _script_twist(n: int, amp: float, centre, direction, pitch_mm, rng, **_) -> _Script:
    c, d, s, w = _one_contact(n)
    c[:] = centre
    w[:, 0] = amp * _ramp(_phase(n))
    return c, d, s, w


def _script_slide(n: int, amp: float, centre, direction, pitch_mm, rng, **_) -> _Script:
    c, d, s, w = _one_contact(n)
    phase = _phase(n)
    c[:, 0] = centre + ((phase - 0.5) * 4.0 * pitch_mm)[:, None] * direction
    envelope = _ramp(phase / 0.25) * _ramp((1.0 - phase) / 0.25)
    d[:, 0] = amp * envelope
    s[:, 0] = (0.3 * pitch_mm * envelope)[:, None] * direction
    return c, d, s, w


def _script_poke(n: int, amp: float, centre, direction, pitch_mm, rng, *, reference) -> _Script:
    c, d, s, w = _one_contact(n)
    lo, hi = reference.min(axis=0), reference.max(axis=0)
    t = 0
    while t < n:
        length = int(rng.integers(14, 31))
        tau = np.arange(min(length + 1, n - t))
        envelope = np.sin(np.pi * tau / length) ** 2
        envelope[envelope < 1e-12] = 0.0  # exactly unloaded at both ends
        where = rng.uniform(lo, hi)
        shear_dir = rng.uniform(0.0, 2.0 * math.pi)
        shear = rng.uniform(0.0, 1.0) * amp * pitch_mm
        frames = slice(t, t + tau.size)
        c[frames, 0] = where
        d[frames, 0] = rng.uniform(0.2, 1.5) * amp * envelope
        s[frames, 0] = (shear * envelope)[:, None] * [math.cos(shear_dir), math.sin(shear_dir)]
        w[frames, 0] = rng.uniform(-0.35, 0.35) * amp * envelope
        t += length + int(rng.integers(0, 5))  # a few unloaded frames between pokes
    return c, d, s, w


_SCRIPTS = {
    "rest": _script_rest,
    "press": _script_press,
    "shear": _script_shear,
    "twist": _script_twist,
    "slide": _script_slide,
    "poke": _script_poke,
}


def _dropout_mask(n_frames: int, n: int, fraction: float, rng: np.random.Generator) -> NDArray:
    """(T, N) visibility: round(fraction * N) markers hidden per frame after frame 0, each
    for 2..5 consecutive frames."""
    visible = np.ones((n_frames, n), dtype=bool)
    target = round(fraction * n)
    if target == 0:
        return visible
    remaining = np.zeros(n, dtype=np.int64)  # frames a marker stays hidden, from now
    for t in range(1, n_frames):
        hidden = remaining > 0
        need = target - int(hidden.sum())
        if need > 0:
            # prefer markers seen in the last frame, so hidden runs stay 2..5 frames long
            free = np.flatnonzero(~hidden & visible[t - 1])
            if free.size < need:
                free = np.flatnonzero(~hidden)
            pick = rng.choice(free, size=need, replace=False)
            remaining[pick] = rng.integers(2, 6, size=need)
        visible[t] = remaining == 0
        remaining = np.maximum(remaining - 1, 0)
    return visible
