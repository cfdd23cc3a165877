"""Gather flow fields for fitting the PCA: flow files, videos, folders, simulated pokes."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from tactar.errors import InputError
from tactar.tactile._profile import SensorProfile
from tactar.tactile.offline import load_flow, track_frames, track_input
from tactar.tactile.track import TrackerConfig

RecordingReader = Callable[[Path, str, int], list[NDArray[np.float64]]]
"""Reads the marker flows of one profile from a recorded episode: (path, profile, markers)."""


def _expand(inputs: Sequence[Path]) -> list[Path]:
    """Folders of recordings become their episode files; other paths stay as given."""
    out: list[Path] = []
    for path in map(Path, inputs):
        episodes = sorted(path.glob("*.mcap")) if path.is_dir() else []
        out.extend(episodes or [path])
    return out


def collect_flows(
    profile: SensorProfile,
    inputs: Sequence[Path],
    *,
    synthetic_sequences: int = 0,
    seed: int = 0,
    recordings: RecordingReader | None = None,
) -> NDArray[np.float64]:
    """(M, N, 2) pixel flow pooled over every valid frame of every input.

    Inputs are ``flow.npz`` files, videos, image folders, recorded episodes (``.mcap``)
    or folders of episodes. Episodes are read by ``recordings`` (the recorder's
    :func:`tactar.record.episode_marker_flows`: it lives above this layer).
    """
    assert profile.markers is not None
    pooled: list[NDArray[np.float64]] = []
    config = TrackerConfig(auto_rezero_s=None)
    for path in _expand(inputs):
        if path.suffix == ".mcap" or path.name.endswith(".mcap.part"):
            if recordings is None:
                raise InputError(f"{path}: reading recorded episodes needs a recording reader")
            pooled.extend(recordings(path, profile.name, profile.markers.count))
            continue
        if path.suffix == ".npz":
            data = load_flow(path)
            flow, ok = data["flow"], data.get("frame_valid", np.ones(data["flow"].shape[0], bool))
        else:
            result = track_input(path, profile, config=config, show_progress=True)
            flow, ok = result.flow, result.frame_valid
        if flow.shape[1] != profile.markers.count:
            raise InputError(
                f"{path}: {flow.shape[1]} markers, but {profile.name} has {profile.markers.count}"
            )
        pooled.append(flow[ok])
    if synthetic_sequences:
        from tactar.tactile.synth import synthetic_sequence

        rng = np.random.default_rng(seed)
        for _ in tqdm(range(synthetic_sequences), desc="simulated pokes", unit="seq", disable=None):
            seq = synthetic_sequence(profile, "poke", seed=int(rng.integers(2**31)), degraded=True)
            result = track_frames(((im, 0) for im in seq.images), profile, config=config)
            pooled.append(result.flow[result.frame_valid])
    if not pooled:
        raise InputError("no inputs: give flow files, videos or folders, or --synthetic N")
    return np.concatenate(pooled, axis=0)
