"""Recording episodes to MCAP (one file per episode, Foxglove-readable) and reading them back.

Typical use::

    with Recorder(RecorderConfig(out_dir="recordings", task="wipe")) as rec:
        rec.start_episode(metadata={"notes": "first try"})
        rec.write_arm_state("main", robot.get_state("main"))   # from any thread
        rec.write_command("main", T_world_target, 0.02, time_ns)
        rec.write_marker_frame("left", marker_frame)
        rec.write_image("wrist", frame)
        rec.stop_episode("success")

    episode = load_episode("recordings/20250101-120000_wipe.mcap")
    repair_recording("recordings/20250101-120000_wipe.mcap.part")

See docs/data.md for the channels, units and frames.
"""

from tactar.record._episode import (
    ArmTrack,
    CommandTrack,
    ControllerTrack,
    Episode,
    ImageTrack,
    MarkerTrack,
    load_episode,
)
from tactar.record._errors import BadRecordingError, RecordingError
from tactar.record._recorder import (
    LABELS,
    EpisodeInfo,
    Recorder,
    RecorderConfig,
    RecorderStats,
    SensorInfo,
)
from tactar.record._repair import RepairReport, repair_recording

__all__ = [
    "LABELS",
    "ArmTrack",
    "BadRecordingError",
    "CommandTrack",
    "ControllerTrack",
    "Episode",
    "EpisodeInfo",
    "ImageTrack",
    "MarkerTrack",
    "Recorder",
    "RecorderConfig",
    "RecorderStats",
    "RecordingError",
    "RepairReport",
    "SensorInfo",
    "load_episode",
    "repair_recording",
]
