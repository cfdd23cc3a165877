"""Training windows from a zarr export (docs/data.md), in the policy's own frames and scales.

One window per step ``t`` of an episode: the slow policy's observation history (``obs_steps``
samples ``obs_stride`` steps apart, ending at ``t``), the action chunk ``t .. t+horizon-1``
and the fast feedback (tactile PCA or wrench) at the same steps. Indices past an episode's
ends repeat its first / last row, as in diffusion_policy's sampler.

Relative trajectories (the paper's "relative trajectory"): the commanded poses of a chunk
are expressed in the frame of the measured TCP at ``t`` (``T_base^-1 T``), per arm, so the
same motion learnt at one place of the table applies at another; the observed poses too
when the policy has cameras (``WindowSpec.relative_obs``). With ``WindowSpec.anchor`` the
base is a tracked object's pose at ``t`` instead (the workpiece): a motion defined on the
object (a stroke over a vase) is then the same numbers wherever the object is.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from tactar.errors import InputError
from tactar.schema import (
    Key,
    dataset_key,
    is_image_key,
    names_with,
    parse_dataset_key,
    pose9_from_parts,
    pose9_parts,
)

Array = NDArray[np.float32]


@dataclass(frozen=True)
class FeatureSpec:
    """Which zarr keys the policy reads, in order (stored in the checkpoint).

    Attributes:
        arms: arm names, in the order of the ``action`` columns.
        proprio: per-step low-dim observation keys of the slow policy.
        feedback: fast-policy input keys (the tactile PCA embeddings or the wrenches).
        cameras: image keys (``<camera>_img``) of the slow policy.
        sensors: tactile sensors whose ``_marker_offset_emb`` is used (for the live PCA).
        rate_hz: the export's step rate.
        objects: task objects whose ``_object_pose`` is observed (a tracker on a real rig).
    """

    arms: tuple[str, ...]
    proprio: tuple[str, ...]
    feedback: tuple[str, ...]
    cameras: tuple[str, ...]
    sensors: tuple[str, ...]
    rate_hz: float
    objects: tuple[str, ...] = ()

    @property
    def action_dim(self) -> int:
        return 10 * len(self.arms)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureSpec:
        fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**fields)


def choose_features(keys: set[str], *, rate_hz: float, feedback: str = "auto",
                    cameras: bool = True, wrench_obs: bool = True,
                    objects: bool = True) -> FeatureSpec:
    """The default features of a dataset with these ``data/`` keys.

    ``feedback``: "tactile" (every ``*_marker_offset_emb``), "force" (every arm's TCP
    wrench) or "auto" (tactile when the data has it, else force).
    """
    arms = names_with(keys, Key.ROBOT_TCP_POSE)
    if not arms:
        raise InputError("the dataset has no <arm>_robot_tcp_pose key: is it a tactar export?")
    missing = [dataset_key(k, a) for a in arms
               for k in (Key.TARGET_TCP_POSE, Key.TARGET_GRIPPER_WIDTH, Key.ROBOT_GRIPPER_WIDTH)
               if dataset_key(k, a) not in keys]
    if missing:
        raise InputError(f"the dataset lacks {', '.join(missing)}")
    sensors = names_with(keys, Key.MARKER_OFFSET_EMB)
    tactile = tuple(dataset_key(Key.MARKER_OFFSET_EMB, s) for s in sensors)
    wrenches = tuple(dataset_key(Key.ROBOT_TCP_WRENCH, a) for a in arms
                     if dataset_key(Key.ROBOT_TCP_WRENCH, a) in keys)
    if feedback == "auto":
        feedback = "tactile" if tactile else "force"
    if feedback == "tactile":
        if not tactile:
            raise InputError("--feedback tactile: the dataset has no *_marker_offset_emb key")
        fast = tactile
    elif feedback == "force":
        if len(wrenches) != len(arms):
            raise InputError("--feedback force: the dataset lacks <arm>_robot_tcp_wrench")
        fast = wrenches
    else:
        raise InputError(f"unknown feedback {feedback!r}; use tactile, force or auto")
    proprio = ([dataset_key(Key.ROBOT_TCP_POSE, a) for a in arms]
               + [dataset_key(Key.ROBOT_GRIPPER_WIDTH, a) for a in arms])
    if wrench_obs:
        proprio += list(wrenches)
    proprio += list(tactile)
    tracked = names_with(keys, Key.OBJECT_POSE) if objects else ()
    proprio += [dataset_key(Key.OBJECT_POSE, o) for o in tracked]
    cams = (tuple(dataset_key(Key.IMAGE, c) for c in names_with(keys, Key.IMAGE))
            if cameras else ())
    return FeatureSpec(arms=arms, proprio=tuple(proprio), feedback=fast, cameras=cams,
                       sensors=sensors, rate_hz=float(rate_hz), objects=tracked)


# ------------------------------------------------------------------ relative poses


def to_relative(pose: Array, base: Array) -> Array:
    """Poses (..., 9) [xyz, 6D] in the frame of ``base`` (..., 9) (broadcast)."""
    p_b, R_b = pose9_parts(base)
    p, R = pose9_parts(pose)
    p_rel = np.einsum("...ji,...j->...i", R_b, p - p_b)
    return pose9_from_parts(p_rel, np.einsum("...ji,...jk->...ik", R_b, R))


def to_absolute(rel: Array, base: Array) -> Array:
    """Inverse of :func:`to_relative`: poses in the world frame."""
    p_b, R_b = pose9_parts(base)
    p_rel, R_rel = pose9_parts(rel)
    p = np.einsum("...ij,...j->...i", R_b, p_rel) + p_b
    return pose9_from_parts(p, np.einsum("...ij,...jk->...ik", R_b, R_rel))


# ------------------------------------------------------------------ normaliser


@dataclass
class Normalizer:
    """Per-dimension affine map of a feature to [-1, 1] (``x * scale + offset``)."""

    scale: Array
    offset: Array

    @classmethod
    def fit(cls, x: NDArray[Any], *, eps: float = 1e-4,
            include: tuple[NDArray[Any], NDArray[Any]] | None = None) -> Normalizer:
        """``include``: (lo, hi) per dimension that the range must cover besides the data
        (NaN: no bound), so that a dimension the data barely moves (a gripper closed through
        every demonstration) keeps a physical scale: the network's small errors stay small
        in metres instead of being read back at scale 1."""
        flat = np.asarray(x, dtype=np.float64).reshape(-1, x.shape[-1])
        lo, hi = flat.min(axis=0), flat.max(axis=0)
        if include is not None:
            lo = np.fmin(lo, np.asarray(include[0], np.float64))
            hi = np.fmax(hi, np.asarray(include[1], np.float64))
        span = hi - lo
        # a constant dimension is centred, not blown up
        scale = np.where(span > eps, 2.0 / np.maximum(span, eps), 1.0)
        offset = np.where(span > eps, -1.0 - lo * scale, -(lo + hi) / 2.0)
        return cls(scale.astype(np.float32), offset.astype(np.float32))

    def __call__(self, x: NDArray[Any]) -> Array:
        return (np.asarray(x, np.float32) * self.scale + self.offset).astype(np.float32)

    def inverse(self, y: NDArray[Any]) -> Array:
        return ((np.asarray(y, np.float32) - self.offset) / self.scale).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        return {"scale": self.scale.tolist(), "offset": self.offset.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalizer:
        return cls(np.asarray(d["scale"], np.float32), np.asarray(d["offset"], np.float32))


# ------------------------------------------------------------------ the dataset


@dataclass
class ReplayData:
    """The arrays of a zarr export held in memory (small: low-dim + downscaled images)."""

    path: Path
    data: dict[str, NDArray[Any]]
    episode_ends: NDArray[np.int64]
    rate_hz: float
    attrs: dict[str, Any]
    pcas: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return len(self.episode_ends)

    def episode_slices(self) -> list[slice]:
        starts = np.concatenate([[0], self.episode_ends[:-1]])
        return [slice(int(a), int(b)) for a, b in zip(starts, self.episode_ends, strict=True)]


def load_replay(path: str | Path, *, image_hw: tuple[int, int] = (96, 128),
                keys: set[str] | None = None) -> ReplayData:
    """Read a zarr export; images are resized to ``image_hw`` (RGB uint8) on the way in."""
    import zarr

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such dataset (make one with `tactar export DIR --to zarr`)")
    try:
        root = zarr.open_group(str(p), mode="r")
        group = cast("zarr.Group", root["data"])
        ends = np.asarray(cast("zarr.Array", root["meta/episode_ends"])[:], dtype=np.int64)
    except Exception as exc:  # zarr raises several kinds for a folder that is not a group
        raise InputError(f"{p}: not a tactar zarr export ({exc})") from exc
    names = set(group.keys()) if keys is None else keys & set(group.keys())
    data: dict[str, NDArray[Any]] = {}
    for key in sorted(names):
        arr = group[key]
        if is_image_key(key):
            data[key] = _resized_images(arr, image_hw)
        else:
            data[key] = np.asarray(cast("zarr.Array", arr)[...])
    total = int(ends[-1]) if len(ends) else 0
    for key, value in data.items():
        if len(value) != total:
            raise InputError(f"{p}: data/{key} has {len(value)} rows, episode_ends say {total}")
    pcas: dict[str, dict[str, Any]] = {}
    if "pca" in cast("zarr.Group", root["meta"]):
        for sensor in cast("zarr.Group", root["meta/pca"]).group_keys():
            g = cast("zarr.Group", root[f"meta/pca/{sensor}"])
            pcas[sensor] = {
                "profile": g.attrs.get("profile", sensor),
                "mean": np.asarray(cast("zarr.Array", g["mean"])[...], np.float64),
                "components": np.asarray(cast("zarr.Array", g["components"])[...], np.float64),
            }
    attrs: dict[str, Any] = dict(root.attrs)
    return ReplayData(p, data, ends, float(attrs.get("rate_hz", 24.0)), attrs, pcas)


def resize_image(image: NDArray[np.uint8], hw: tuple[int, int]) -> NDArray[np.uint8]:
    """An RGB image at the policy's (H, W): the one resize of training and run time."""
    import cv2

    if image.shape[:2] == tuple(hw):
        return np.asarray(image, np.uint8)
    resized = cv2.resize(image, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)
    return cast("NDArray[np.uint8]", resized)


def _resized_images(arr: Any, image_hw: tuple[int, int]) -> NDArray[np.uint8]:
    h, w = image_hw
    out = np.empty((arr.shape[0], h, w, 3), np.uint8)
    step = max(1, arr.chunks[0] if hasattr(arr, "chunks") else 64)
    for a in range(0, arr.shape[0], step):
        block = np.asarray(arr[a:a + step])
        for i, img in enumerate(block):
            out[a + i] = resize_image(img, image_hw)
    return out


@dataclass
class Windows:
    """Every training window of a dataset, normalised, as float32 arrays (B first).

    Attributes:
        proprio: (B, obs_steps, P) slow observation (relative poses where configured).
        images: {camera key: (B, obs_steps, H, W, 3) uint8}.
        actions: (B, horizon, A) action chunk (relative to the base pose where configured).
        feedback: (B, horizon, F) fast input at the action steps.
        episode: (B,) episode index of each window.
    """

    proprio: Array
    images: dict[str, NDArray[np.uint8]]
    actions: Array
    feedback: Array
    episode: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.actions)


TCP_OBS: dict[str, bool | None] = {"auto": None, "relative": True, "world": False}
"""The names of :attr:`WindowSpec.relative_obs` (``tactar train --tcp-obs``)."""


@dataclass(frozen=True)
class WindowSpec:
    """How windows are cut: ``obs_steps`` observations ``obs_stride`` apart, ``horizon`` actions.

    Attributes:
        relative: actions relative to the TCP at the last observation (else world poses).
        relative_obs: observed TCP poses relative to the last one too (the paper's "relative
            proprioception"); it hides where the arm is, so it suits policies that see the
            scene in camera images. None: relative when the policy has cameras, else absolute.
        objects_in_tcp: observed object poses are in each arm's TCP frame (where the object is
            from the gripper, as a wrist camera sees it), else in the world frame. In the TCP
            frame the offset the arm must close is the observation itself; in the world frame
            the network has to learn to subtract two inputs of 0.3 m range to the millimetre.
        anchor: with ``relative``, the tracked object (``<name>_object_pose``) whose pose at
            the last observation the actions are relative to, instead of the TCP. A chunk
            anchored at the TCP must get the object's place from the observation to the
            millimetre; anchored at the object, where the tool goes on it is the same in
            every demonstration, and the chunk follows the object to its measured pose.
            The observed TCP poses are then in the object's frame too (not ``relative_obs``).
        anchor_within: with ``anchor``, the object's frame only for the windows whose arm is
            within this distance (m, TCP to the object's origin) of it at the last
            observation; the others are anchored at the TCP as without an anchor. A task
            whose first phase is on another object (wipe: the eraser's pedestal) keeps it in
            the TCP's frame, and the stroke on the workpiece is in the workpiece's. The
            observed TCP poses stay as without an anchor; the arm's pose in the object's
            frame and whether it is within the distance are observed besides them (the
            chunk's frame must be known from the observation, as it is at run time).
    """

    obs_steps: int = 2
    obs_stride: int = 2
    horizon: int = 32
    relative: bool = True
    relative_obs: bool | None = None
    objects_in_tcp: bool = True
    anchor: str | None = None
    anchor_within: float | None = None

    def __post_init__(self) -> None:
        if self.anchor_within is not None and (self.anchor is None or self.anchor_within <= 0):
            raise InputError("anchor_within needs an anchor object and a distance > 0 m "
                             "(--anchor OBJECT --anchor-within M)")

    def resolved(self, has_cameras: bool) -> WindowSpec:
        if self.relative_obs is not None:
            return self
        return replace(self, relative_obs=has_cameras)


def chunk_rows(n: int, horizon: int) -> NDArray[np.intp]:
    """(n, horizon) rows of an ``n``-step episode that each step's action chunk covers (the
    last row repeated past the end)."""
    return np.clip(np.arange(n)[:, None] + np.arange(horizon), 0, n - 1)


def raw_windows(replay: ReplayData, features: FeatureSpec, spec: WindowSpec) -> Windows:
    """Un-normalised windows (relative poses applied)."""
    props, acts, fbs, eps = [], [], [], []
    images: dict[str, list[NDArray[np.uint8]]] = {c: [] for c in features.cameras}
    for e, sl in enumerate(replay.episode_slices()):
        n = sl.stop - sl.start
        if n < 1:
            continue
        t = np.arange(n)
        obs_idx = np.clip(t[:, None] - spec.obs_stride * np.arange(spec.obs_steps - 1, -1, -1),
                          0, n - 1)
        act_idx = chunk_rows(n, spec.horizon)
        ep = {k: v[sl] for k, v in replay.data.items()}
        props.append(episode_proprio(ep, features, obs_idx,
                                     relative=bool(spec.resolved(bool(features.cameras))
                                                   .relative_obs),
                                     objects_in_tcp=spec.objects_in_tcp,
                                     anchor=spec.anchor, anchor_within=spec.anchor_within))
        acts.append(episode_actions(ep, features, act_idx, t, relative=spec.relative,
                                    anchor=spec.anchor, anchor_within=spec.anchor_within))
        fbs.append(np.concatenate([ep[k][act_idx].reshape(n, spec.horizon, -1)
                                   for k in features.feedback], axis=-1).astype(np.float32))
        for c in features.cameras:
            images[c].append(ep[c][obs_idx])
        eps.append(np.full(n, e, np.int64))
    if not acts:
        raise InputError(f"{replay.path}: no episode has any step")
    return Windows(
        proprio=np.concatenate(props), images={c: np.concatenate(v) for c, v in images.items()},
        actions=np.concatenate(acts), feedback=np.concatenate(fbs), episode=np.concatenate(eps),
    )


def episode_proprio(ep: dict[str, NDArray[Any]], features: FeatureSpec,
                    obs_idx: NDArray[np.intp], *, relative: bool,
                    objects_in_tcp: bool = False, anchor: str | None = None,
                    anchor_within: float | None = None) -> Array:
    """(B, obs_steps, P) proprio features at ``obs_idx`` (B, obs_steps) of one episode
    (each object pose once per arm, in that arm's TCP frame, when ``objects_in_tcp``; the
    TCP poses in the ``anchor`` object's frame at the last step, the actions' frame, when
    given: the chunk's first target is then close to an input, as it is at the TCP; with
    ``anchor_within``, that pose and whether the arm is within the distance follow each
    arm's TCP pose, which stays as without an anchor)."""
    parts = []
    tcps = [ep[dataset_key(Key.ROBOT_TCP_POSE, a)][obs_idx].astype(np.float32)
            for a in features.arms] if objects_in_tcp else []
    base = obj = None
    if anchor is not None:
        rows = _rows(ep, obs_idx[:, -1], features, anchor)
        if anchor_within is None:
            base = action_base(rows, features, anchor)
        else:
            obj = action_base(rows, features, anchor)
    for key in features.proprio:
        x = ep[key][obs_idx].astype(np.float32)
        x = x.reshape(*obs_idx.shape, -1)
        parsed = parse_dataset_key(key)
        if base is not None and parsed is not None and parsed.key is Key.ROBOT_TCP_POSE:
            x = to_relative(x, base[parsed.name][:, None, :])
        elif parsed is not None and parsed.key is Key.ROBOT_TCP_POSE:
            if obj is not None:
                in_obj = to_relative(x, obj[parsed.name][:, None, :])
                near = np.linalg.norm(in_obj[..., :3], axis=-1, keepdims=True)
                parts += [in_obj, (near < anchor_within).astype(np.float32)]
            if relative:
                x = to_relative(x, x[:, -1:, :])
        if objects_in_tcp and parsed is not None and parsed.key is Key.OBJECT_POSE:
            parts += [to_relative(x, tcp) for tcp in tcps]
            continue
        parts.append(x)
    return np.concatenate(parts, axis=-1).astype(np.float32)


def episode_actions(ep: dict[str, NDArray[Any]], features: FeatureSpec, act_idx: NDArray[np.intp],
                    base_idx: NDArray[np.intp], *, relative: bool,
                    anchor: str | None = None, anchor_within: float | None = None) -> Array:
    """(B, horizon, 10 * arms) commanded pose + width per arm, relative to the base pose
    (the arm's TCP, or the ``anchor`` object's pose: see :func:`action_base`) at ``base_idx``."""
    parts = []
    bases: dict[str, Array] = {}
    if relative:
        bases = action_base(_rows(ep, base_idx, features, anchor), features, anchor,
                            within=anchor_within)
    for arm in features.arms:
        pose = ep[dataset_key(Key.TARGET_TCP_POSE, arm)][act_idx].astype(np.float32)
        if relative:
            pose = to_relative(pose, bases[arm][:, None, :])
        width = ep[dataset_key(Key.TARGET_GRIPPER_WIDTH, arm)][act_idx].astype(np.float32)
        parts += [pose, width.reshape(*act_idx.shape, 1)]
    return np.concatenate(parts, axis=-1).astype(np.float32)


def _rows(ep: dict[str, NDArray[Any]], idx: NDArray[np.intp], features: FeatureSpec,
          anchor: str | None) -> dict[str, NDArray[Any]]:
    """The rows ``idx`` of the keys :func:`action_base` reads (not the camera images)."""
    keys = [dataset_key(Key.ROBOT_TCP_POSE, a) for a in features.arms]
    if anchor is not None:
        keys.append(dataset_key(Key.OBJECT_POSE, anchor))
    return {k: ep[k][idx] for k in keys if k in ep}


def action_base(values: Mapping[str, Any], features: FeatureSpec,
                anchor: str | None, *, within: float | None = None) -> dict[str, Array]:
    """Per arm, the pose9 relative actions are anchored to: its TCP, or the ``anchor``
    object's tracked pose (one for all arms), from ``values`` (keys as in the dataset);
    with ``within``, the object's only where the arm's TCP is within that distance (m) of
    it, elsewhere the TCP's (row by row, for (..., 9) values)."""
    tcps = {a: np.asarray(values[dataset_key(Key.ROBOT_TCP_POSE, a)], np.float32)
            for a in features.arms}
    if anchor is None:
        return tcps
    key = dataset_key(Key.OBJECT_POSE, anchor)
    if anchor not in features.objects or key not in values:
        raise InputError(
            f"actions anchored at {anchor!r}, but {key} is not among the observed object poses "
            f"({', '.join(features.objects) or 'none'}); record the object's pose or drop --anchor")
    base = np.asarray(values[key], np.float32)
    if within is None:
        return {a: base for a in features.arms}
    out = {}
    for a, tcp in tcps.items():
        near = np.linalg.norm(tcp[..., :3] - base[..., :3], axis=-1, keepdims=True) < within
        out[a] = np.where(near, base, tcp).astype(np.float32)
    return out


def action_range(replay: ReplayData, features: FeatureSpec) -> tuple[Array, Array]:
    """The range each action column must cover whatever the demonstrations commanded: a
    gripper's from closed (0) to its widest measured opening; NaN elsewhere (the data's)."""
    lo = np.full(features.action_dim, np.nan, np.float32)
    hi = np.full(features.action_dim, np.nan, np.float32)
    for i, arm in enumerate(features.arms):
        width = replay.data[dataset_key(Key.ROBOT_GRIPPER_WIDTH, arm)]
        lo[10 * i + 9], hi[10 * i + 9] = 0.0, float(np.max(width)) if len(width) else 0.0
    return lo, hi


def action_to_targets(action: NDArray[Any], base: dict[str, NDArray[Any]], features: FeatureSpec,
                      *, relative: bool) -> dict[str, tuple[Array, float]]:
    """One (A,) action -> {arm: (world pose9, gripper width m)}."""
    out = {}
    for i, arm in enumerate(features.arms):
        a = np.asarray(action[10 * i: 10 * i + 10], np.float32)
        pose = to_absolute(a[:9], np.asarray(base[arm], np.float32)) if relative else a[:9]
        out[arm] = (pose, float(a[9]))
    return out
