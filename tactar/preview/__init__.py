"""Desktop 3D previews in viser: playback of a recorded episode with a timeline slider
(:func:`play_episode`), or a live watcher of ``tactar serve`` (:func:`preview_live`)."""

from tactar.preview._live import LivePreview, preview_live
from tactar.preview._playback import Playback, play_episode

__all__ = ["LivePreview", "Playback", "play_episode", "preview_live"]
