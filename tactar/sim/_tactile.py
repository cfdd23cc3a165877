"""Simulated optical tactile fingertips: MuJoCo pad contacts -> gel-frame contact patches ->
marker displacement field (:class:`tactar.tactile.synth.MarkerFieldModel`) -> marker image
(:class:`tactar.tactile.synth.TactileImageRenderer`), at the sensor's frame rate.

Gel frame: each pad has a site ``<arm>/gel_<a|b>`` on its surface whose axes are the gel
frame of ``docs/conventions.md`` (x = image right = TCP x, y = image down, z out of the gel
towards the other finger); it moves with its finger, so it equals the profile's
``[mount]`` only at the profile's nominal opening.

Contact model (all per pad, from every MuJoCo contact between the pad geom and anything):

* the contact region is the gel-frame bounding box of the contact points (+0.5 mm);
* indentation depth = total normal force / ``normal_n_per_mm`` (clipped to 1.5 mm); it
  dilates the gel around the region: the FOTS dilation kernel applied to the offset from
  the nearest point of the region (markers under a flat object stay, those at its edges
  move out; a point contact is exactly the point model);
* shear and twist act through a grid of patches 3 mm apart covering the region (one
  patch for a point contact);
* shear = total tangential force on the gel / ``shear_n_per_mm`` (MuJoCo's friction cone
  already clips it: sticking contacts shear the gel elastically, sliding ones saturate at
  mu * F_n, i.e. stick/slip), clipped to 2 mm;
* twist = torque about gel z at the centre of pressure / ``twist_nm_per_rad``;
* per-patch depth, shear and twist are divided by the patches' kernel overlap at the centre
  of pressure, so a large flat contact shears the gel by the same amount as a small one.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from tactar.camera import Frame, FrameSource
from tactar.errors import SourceDisconnected
from tactar.geometry import vector_norm
from tactar.sim._robot import SimRobot
from tactar.tactile import SensorProfile, load_profile
from tactar.tactile.synth import Contact, MarkerFieldModel, TactileImageRenderer, reference_grid

PATCH_PITCH_MM = 3.0
MAX_DEPTH_MM = 1.5
MAX_SHEAR_MM = 2.0


@dataclass(frozen=True)
class GelStiffness:
    """How hard a gel is (tuned so a 20-25 N grasp indents ~1 mm, like the real sensors)."""

    normal_n_per_mm: float = 20.0
    shear_n_per_mm: float = 10.0
    twist_nm_per_rad: float = 0.05


GEL_STIFFNESS = {
    "gelsight-mini": GelStiffness(20.0, 10.0, 0.05),  # harder gel
    "mctac-5x5": GelStiffness(12.0, 6.0, 0.03),  # softer gel
}


@dataclass(frozen=True)
class _Patches:
    """Contact patches as arrays (the field model's fast path): K patches, plus the contact
    region (gel-frame rectangle, mm) and its indentation depth for the dilation."""

    center_mm: NDArray[np.float64]  # (K, 2)
    depth_mm: NDArray[np.float64]  # (K,)
    shear_mm: NDArray[np.float64]  # (K, 2)
    twist_rad: NDArray[np.float64]  # (K,)
    region_lo_mm: NDArray[np.float64]  # (2,)
    region_hi_mm: NDArray[np.float64]  # (2,)
    region_depth_mm: float = 0.0

    def as_kwargs(self) -> dict[str, NDArray[np.float64]]:
        """Shear and twist patches for the field model (their dilation is done per region)."""
        return {
            "center_mm": self.center_mm,
            "depth_mm": np.zeros_like(self.depth_mm),
            "shear_mm": self.shear_mm,
            "twist_rad": self.twist_rad,
        }


def _to_contacts(p: _Patches | None) -> list[Contact]:
    if p is None:
        return []
    return [
        Contact(
            tuple(p.center_mm[i]), float(p.depth_mm[i]), tuple(p.shear_mm[i]), float(p.twist_rad[i])
        )
        for i in range(p.depth_mm.shape[0])
    ]


def _region(p: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Contact region of contact points ``p`` (M, 2) mm: their bounding box, +0.5 mm."""
    return p.min(axis=0) - 0.5, p.max(axis=0) + 0.5


def _patch_grid(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Patch centres covering the contact region of points ``p`` (M, 2) mm."""
    lo, hi = _region(p)
    if np.all(hi - lo < PATCH_PITCH_MM * 1.5):
        return ((lo + hi) / 2)[None, :]
    xs = np.arange(lo[0], hi[0] + 1e-9, PATCH_PITCH_MM)
    ys = np.arange(lo[1], hi[1] + 1e-9, PATCH_PITCH_MM)
    xx, yy = np.meshgrid(xs + (hi[0] - xs[-1]) / 2, ys + (hi[1] - ys[-1]) / 2)
    return np.stack([xx.ravel(), yy.ravel()], axis=1)


@dataclass(frozen=True)
class TactileSample:
    """One simulated tactile frame.

    Attributes:
        time_ns: simulated capture time.
        index: frame number from 0.
        reference_px: (N, 2) unloaded marker centres, pixel (x, y).
        positions_px: (N, 2) ground-truth marker centres, pixel (x, y).
        patches: the gel-frame contact patches that produced them (see :attr:`contacts`).
        image: (H, W, 3) uint8 BGR marker image, or None when images are disabled.
        normal_force_n: total normal force on the pad.
    """

    time_ns: int
    index: int
    reference_px: NDArray[np.float64]
    positions_px: NDArray[np.float64]
    patches: _Patches | None
    image: NDArray[np.uint8] | None
    normal_force_n: float

    @property
    def contacts(self) -> list[Contact]:
        """The contact patches as :class:`tactar.tactile.synth.Contact` (gel frame, mm)."""
        return _to_contacts(self.patches)

    @property
    def flow_px(self) -> NDArray[np.float64]:
        return self.positions_px - self.reference_px


class SimTactileSensor:
    """One simulated gel pad (finger ``side`` "a" or "b" of ``arm``).

    Args:
        robot: the simulated robot.
        arm: arm name.
        side: "a" (the -y finger, GelSight Mini by default) or "b" (+y, MCTac).
        profile: sensor profile or name; default from the finger.
        render_images: also render marker images (off: only the ground-truth field).
        degraded: blur, noise and uneven lighting like a real sensor image.
        stretch_dots: let printed dots grow with the local gel dilation (costs ~1 ms/frame).
        seed: seed of the image noise.
    """

    def __init__(
        self,
        robot: SimRobot,
        arm: str,
        side: str,
        *,
        profile: SensorProfile | str | None = None,
        render_images: bool = True,
        degraded: bool = True,
        stretch_dots: bool = False,
        seed: int = 0,
    ) -> None:
        from tactar.sim._panda import PAD_PROFILES

        if side not in ("a", "b"):
            raise ValueError(f"side must be 'a' or 'b', got {side!r}")
        self.robot = robot
        self.arm = arm
        self.side = side
        chosen = profile or PAD_PROFILES[0 if side == "a" else 1]
        self.profile = chosen if isinstance(chosen, SensorProfile) else load_profile(chosen)
        self.name = f"{arm}/{self.profile.name}"
        self.stiffness = GEL_STIFFNESS.get(self.profile.name, GelStiffness())
        self.model = MarkerFieldModel(self.profile)
        opts = {"blur_sigma_px": 1.0, "noise_sigma": 7.0 / 255.0, "uneven_lighting": 0.3}
        self.image_options: dict[str, float | int] = {"seed": seed, **(opts if degraded else {})}
        """How this pad's images are drawn (:class:`TactileImageRenderer` keywords): a
        renderer made with them elsewhere (another process) draws the same images."""
        self.renderer = (
            TactileImageRenderer(self.profile, **self.image_options)  # type: ignore[arg-type]
            if render_images
            else None
        )
        self.reference_px = reference_grid(self.profile)
        self.stretch_dots = stretch_dots
        self._reference_mm = self.model.to_gel_mm(self.reference_px)
        self._site = robot.model.site(f"{arm}/gel_{side}").id
        self._geom = robot.model.geom(f"{arm}/pad_{side}").id
        self._period_ns = round(1e9 / self.profile.fps)
        self._next_ns = robot.time_ns
        self._count = 0
        self._f6 = np.zeros(6)
        self.latest: TactileSample | None = None
        self._cond = threading.Condition()
        self._attached = False
        self._listeners: list[Callable[[TactileSample], None]] = []

    def add_sample_listener(self, listener: Callable[[TactileSample], None]) -> None:
        """Also call ``listener(sample)`` with every new sample, on the simulation thread
        and under the robot lock: hand the sample on, do not work there."""
        self._listeners.append(listener)

    @property
    def frame_count(self) -> int:
        return self._count

    def attach(self) -> None:
        """Produce frames at the profile's rate while the simulation advances."""
        if not self._attached:
            self._attached = True
            self._next_ns = self.robot.time_ns
            self.robot.add_tick_callback(self._on_tick)

    def detach(self) -> None:
        if self._attached:
            self._attached = False
            self.robot.remove_tick_callback(self._on_tick)

    def _on_tick(self, robot: SimRobot) -> None:
        now = robot.time_ns
        if now < self._next_ns:
            return
        self._next_ns += self._period_ns
        if self._next_ns <= now:
            self._next_ns = now + self._period_ns
        # in real time the image is drawn by its reader, outside the robot lock
        sample = self.sample(render=not robot.running)
        with self._cond:
            self.latest = sample
            self._cond.notify_all()
        for listener in self._listeners:
            listener(sample)

    # ------------------------------------------------------------------ model
    def gel_contacts(self) -> tuple[list[Contact], float]:
        """Current contact patches on this pad (gel frame, mm) and the total normal force."""
        patches, force = self._patches()
        return _to_contacts(patches), force

    def _patches(self) -> tuple[_Patches | None, float]:
        m, d = self.robot.model, self.robot.data
        if d.ncon == 0:
            return None, 0.0
        geoms = d.contact.geom.reshape(-1, 2)
        rows = np.flatnonzero((geoms == self._geom).any(axis=1))
        if rows.size == 0:
            return None, 0.0
        R = d.site_xmat[self._site].reshape(3, 3)
        origin = d.site_xpos[self._site]
        f6 = np.empty((rows.size, 6))
        for j, i in enumerate(rows):
            mujoco.mj_contactForce(m, d, int(i), f6[j])
        frames = d.contact.frame.reshape(-1, 3, 3)[rows]  # rows: normal, t1, t2 (world)
        sign = np.where(geoms[rows, 1] == self._geom, 1.0, -1.0)  # force on the pad
        f_gel = sign[:, None] * np.einsum("kj,kji,il->kl", f6[:, :3], frames, R)
        tau_z = sign * np.einsum("kj,kji,i->k", f6[:, 3:], frames, R[:, 2])
        pts = (d.contact.pos.reshape(-1, 3)[rows] - origin) @ R
        fn = np.maximum(0.0, -f_gel[:, 2])  # pressing into the gel is along -z_gel
        ft = f_gel[:, :2]
        tn = tau_z
        p = pts[:, :2] * 1e3  # mm
        fn_a = fn
        total_n = float(fn_a.sum())
        if total_n < 1e-3:
            return None, total_n
        cop = (p * fn_a[:, None]).sum(axis=0) / total_n
        ft_a = ft
        r = p - cop
        torque = float(np.sum(r[:, 0] * ft_a[:, 1] - r[:, 1] * ft_a[:, 0]) * 1e-3 + np.sum(tn))
        k = self.stiffness
        depth = min(MAX_DEPTH_MM, total_n / k.normal_n_per_mm)
        shear = ft_a.sum(axis=0) / k.shear_n_per_mm
        norm = vector_norm(shear)
        if norm > MAX_SHEAR_MM:
            shear *= MAX_SHEAR_MM / norm
        twist = torque / k.twist_nm_per_rad
        patches = self._normalised(_patch_grid(p), cop, depth, shear, twist, _region(p))
        return patches, total_n

    def _normalised(
        self,
        centres: NDArray[np.float64],
        cop: NDArray[np.float64],
        depth: float,
        shear: NDArray[np.float64],
        twist: float,
        region: tuple[NDArray[np.float64], NDArray[np.float64]],
    ) -> _Patches:
        r2 = np.sum((centres - cop) ** 2, axis=1)
        m = self.model
        n_s = max(1.0, float(np.exp(-0.5 * r2 / m.sigma_shear_mm**2).sum()))
        n_t = max(1.0, float(np.exp(-0.5 * r2 / m.sigma_twist_mm**2).sum()))
        n_d = max(1.0, float(np.exp(-0.5 * r2 / m.sigma_dilate_mm**2).sum()))
        k = centres.shape[0]
        return _Patches(
            center_mm=centres,
            depth_mm=np.full(k, depth / n_d),
            shear_mm=np.tile(shear / n_s, (k, 1)),
            twist_rad=np.full(k, twist / n_t),
            region_lo_mm=region[0],
            region_hi_mm=region[1],
            region_depth_mm=depth,
        )

    def _dilation_px(self, p: _Patches) -> NDArray[np.float64]:
        """Outward flow around the contact region: the FOTS dilation kernel applied to the
        offset from the nearest point of the region (zero inside it), so a point contact
        gives exactly the point model and a flat object pushes markers out at its edges."""
        m = self.model
        x = self._reference_mm
        r = x - np.clip(x, p.region_lo_mm, p.region_hi_mm)
        g = np.exp(-0.5 * np.sum(r * r, axis=1) / m.sigma_dilate_mm**2)
        return (m.dilation_gain * p.region_depth_mm) * r * g[:, None] / m.mm_per_px

    def sample(self, *, render: bool = True) -> TactileSample:
        """Compute a frame from the current contacts, now (call with the robot lock held);
        ``render=False`` leaves the image to :meth:`render_image` (any thread, later)."""
        patches, force = self._patches()
        ref = self.reference_px
        if patches is None:
            positions = ref.copy()
        else:
            positions = (
                ref
                + self.model.displacement_px_arrays(ref, **patches.as_kwargs())
                + self._dilation_px(patches)
            )
        s = TactileSample(
            time_ns=self.robot.time_ns,
            index=self._count,
            reference_px=ref,
            positions_px=positions,
            patches=patches,
            image=None,
            normal_force_n=force,
        )
        self._count += 1
        if render and self.renderer is not None:
            s = dataclasses.replace(s, image=self.render_image(s))
        return s

    def render_image(self, sample: TactileSample) -> NDArray[np.uint8]:
        """The marker image of ``sample`` (needs no lock: it reads only the sample).
        Not thread-safe on one sensor: one thread draws its images."""
        if self.renderer is None:
            raise ValueError("this sensor renders no images; create it with render_images=True")
        scale = None
        if self.stretch_dots and sample.patches is not None:
            scale = self.model.radius_scale_arrays(sample.reference_px,
                                                   **sample.patches.as_kwargs())
        return self.renderer.render(sample.positions_px, radius_scale=scale)

    def source(self, *, timeout_s: float = 1.0) -> SimTactileSource:
        """These frames as a :class:`tactar.camera.FrameSource` (images for the tracker)."""
        return SimTactileSource(self, timeout_s=timeout_s)


class SimTactileSource(FrameSource):
    """The marker images of a :class:`SimTactileSensor`, for the real tactile pipeline."""

    def __init__(self, sensor: SimTactileSensor, *, timeout_s: float = 1.0) -> None:
        if sensor.renderer is None:
            raise ValueError("this sensor renders no images; create it with render_images=True")
        self.sensor = sensor
        self.name = sensor.name
        self._timeout_s = timeout_s
        self._returned = -1

    def open(self) -> None:
        self.sensor.attach()

    def close(self) -> None:
        self.sensor.detach()

    def read(self) -> Frame | None:
        """The next new tactile image; never ends, so never None.

        Raises SourceDisconnected when the running simulator produced no new frame for
        ``timeout_s`` (stalled or stopped): the pipeline reports it and reads again.
        """
        s = self.sensor
        with s._cond:
            fresh = s.latest is not None and s.latest.index != self._returned
            if not fresh:
                if s.robot.running:
                    fresh = s._cond.wait_for(
                        lambda: s.latest is not None and s.latest.index != self._returned,
                        timeout=self._timeout_s,
                    )
                else:
                    with s.robot.lock:
                        s.latest = s.sample()
                    fresh = True
            sample = s.latest
        if not fresh or sample is None:
            raise SourceDisconnected(
                f"simulated sensor {self.name} produced no frame for {self._timeout_s:g} s"
            )
        self._returned = sample.index
        image = sample.image if sample.image is not None else s.render_image(sample)
        return Frame(image=image, time_ns=sample.time_ns, index=sample.index)
