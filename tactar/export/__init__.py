"""Export recorded MCAP episodes to training datasets.

``export_zarr(folder, "data.zarr")`` writes the diffusion_policy ReplayBuffer layout in
zarr format 2 (``data/<key>`` time-first, ``meta/episode_ends``), every stream resampled
onto one timeline by timestamp. docs/data.md lists the keys, shapes, units and frames.
"""

from tactar.export._zarr import (
    EpisodeReport,
    ExportConfig,
    ExportError,
    ExportReport,
    episode_streams,
    export_zarr,
    find_episodes,
    intervention_spans,
)
from tactar.schema import StreamGaps, timeline_ns

__all__ = [
    "EpisodeReport",
    "ExportConfig",
    "ExportError",
    "ExportReport",
    "StreamGaps",
    "episode_streams",
    "export_zarr",
    "find_episodes",
    "intervention_spans",
    "timeline_ns",
]
