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

from tactar.record._episode import Episode, episode_marker_flows, load_episode
from tactar.record._errors import BadRecordingError, OutputExistsError, RecordingError
from tactar.record._file import PART_SUFFIX
from tactar.record._hooks import RecordingRobot, StateSampler, camera_callback, marker_callback
from tactar.record._mcapio import episode_topics
from tactar.record._quality import (
    ForceStability,
    force_stability,
    plot_force_stability,
    rolling_std,
)
from tactar.record._recorder import (
    LABELS,
    EpisodeInfo,
    Recorder,
    RecorderConfig,
    RecorderStats,
    SensorInfo,
)
from tactar.record._repair import RepairReport, relabel_recording, repair_recording
from tactar.record._sim import (
    SimRecordConfig,
    record_loop,
    record_sim_episodes,
    sim_recorder,
    stream_names,
)
from tactar.record._summary import RecordingSummary, list_recordings, topic_counts
from tactar.schema import ArmTrack, CommandTrack, ControllerTrack, ImageTrack, MarkerTrack

__all__ = [
    "LABELS",
    "PART_SUFFIX",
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
    "SimRecordConfig",
    "StateSampler",
    "camera_callback",
    "episode_marker_flows",
    "episode_topics",
    "force_stability",
    "list_recordings",
    "load_episode",
    "marker_callback",
    "plot_force_stability",
    "record_loop",
    "record_sim_episodes",
    "relabel_recording",
    "repair_recording",
    "rolling_std",
    "sim_recorder",
    "stream_names",
    "topic_counts",
]
