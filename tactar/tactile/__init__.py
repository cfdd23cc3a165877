"""Optical tactile sensing: marker detection, tracking, the 3D deformation field, PCA.

Typical use::

    profile = load_profile("gelsight-mini")
    tracker = MarkerTracker(profile)
    frame = tracker.update(image)            # MarkerFrame: reference_px, flow_px, valid, ...
    arrows = marker_arrows(profile, frame)   # ArrowField in the TCP frame
"""

from tactar.tactile._image import to_working_image
from tactar.tactile._profile import (
    MountSpec,
    SensorProfile,
    available_profiles,
    builtin_profile_names,
    load_profile,
)
from tactar.tactile._types import ArrowField, MarkerFrame
from tactar.tactile.baseline import DisplayArrows, DisplayBaseline, GraspStability
from tactar.tactile.detect import DetectorConfig, MarkerDetector
from tactar.tactile.field import MarkerArrows, deformation_field, marker_arrows, wrench_arrows
from tactar.tactile.pca import TactilePCA, fit_pca, load_pca_for
from tactar.tactile.pipeline import TactilePipeline
from tactar.tactile.track import MarkerTracker, TrackerConfig

__all__ = [
    "ArrowField",
    "DetectorConfig",
    "DisplayArrows",
    "DisplayBaseline",
    "GraspStability",
    "MarkerArrows",
    "MarkerDetector",
    "MarkerFrame",
    "MarkerTracker",
    "MountSpec",
    "SensorProfile",
    "TactilePCA",
    "TactilePipeline",
    "TrackerConfig",
    "available_profiles",
    "builtin_profile_names",
    "deformation_field",
    "fit_pca",
    "load_pca_for",
    "load_profile",
    "marker_arrows",
    "to_working_image",
    "wrench_arrows",
]
