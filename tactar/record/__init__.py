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

from tactar.record._episode import Episode, load_episode
from tactar.record._errors import BadRecordingError, OutputExistsError, RecordingError
from tactar.record._hooks import RecordingRobot, StateSampler, camera_callback, marker_callback
from tactar.record._quality import ForceStability, force_stability, rolling_std
from tactar.record._recorder import (
    LABELS,
    EpisodeInfo,
    Recorder,
    RecorderConfig,
    RecorderStats,
    SensorInfo,
)
from tactar.record._repair import RepairReport, relabel_recording, repair_recording
from tactar.record._summary import RecordingSummary, list_recordings
from tactar.schema import ArmTrack, CommandTrack, ControllerTrack, ImageTrack, MarkerTrack

__all__ = [
    "LABELS",
    "ArmTrack",
    "BadRecordingError",
    "CommandTrack",
    "ControllerTrack",
    "Episode",
    "EpisodeInfo",
    "ForceStability",
    "ImageTrack",
    "MarkerTrack",
    "OutputExistsError",
    "Recorder",
    "RecorderConfig",
    "RecorderStats",
    "RecordingError",
    "RecordingRobot",
    "RecordingSummary",
    "RepairReport",
    "SensorInfo",
    "StateSampler",
    "camera_callback",
    "force_stability",
    "list_recordings",
    "load_episode",
    "marker_callback",
    "relabel_recording",
    "repair_recording",
    "rolling_std",
]
