"""Marker detection and tracking on rendered images with known ground truth."""

import numpy as np
import pytest

from tactar.bench.tactile import evaluate, rotation_sequence
from tactar.errors import GridMismatchError, InputError
from tactar.tactile import MarkerTracker, TrackerConfig, load_profile
from tactar.tactile.synth import TactileImageRenderer, reference_grid, synthetic_sequence


@pytest.fixture(scope="module")
def gelsight():
    return load_profile("gelsight-mini")


@pytest.mark.parametrize("kind", ["press", "shear", "twist", "slide", "poke"])
def test_flow_error_on_clean_and_degraded_images(gelsight, kind):
    clean = evaluate(gelsight, synthetic_sequence(gelsight, kind, n_frames=25, seed=1))
    degraded = evaluate(
        gelsight, synthetic_sequence(gelsight, kind, n_frames=25, seed=2, degraded=True)
    )
    assert clean["rms_px"] <= 0.1
    assert degraded["rms_px"] <= 0.25
    assert clean["swaps"] == degraded["swaps"] == 0


@pytest.mark.parametrize("profile_name", ["mctac-5x5", "mctac-5x7"])
def test_other_sensor_profiles_track(profile_name):
    profile = load_profile(profile_name)
    # one pitch: the Gaussian shear of a 1.5-pitch load folds MCTac's sparse grid over itself
    seq = synthetic_sequence(profile, "shear", amplitude=1.0, n_frames=25, degraded=True)
    stats = evaluate(profile, seq)
    assert stats["rms_px"] <= 0.25 and stats["swaps"] == 0


def test_no_swaps_beyond_half_a_pitch(gelsight):
    pitch = gelsight.markers.pitch_px
    shear = synthetic_sequence(gelsight, "shear", amplitude=1.5, n_frames=50, degraded=True)
    stats = evaluate(gelsight, shear)
    assert stats["max_true_flow_px"] >= 1.4 * pitch
    assert stats["swaps"] == 0
    twist = evaluate(gelsight, rotation_sequence(gelsight, max_angle_rad=np.radians(30)))
    assert twist["max_true_flow_px"] >= 2.0 * pitch
    assert twist["swaps"] == 0


def test_missing_markers_are_inferred_and_flagged(gelsight):
    seq = synthetic_sequence(gelsight, "slide", n_frames=40, seed=4, dropout=0.1, degraded=True)
    assert (~seq.visible).any()
    tracker = MarkerTracker(gelsight, TrackerConfig(auto_rezero_s=None))
    inferred_err = []
    for t, image in enumerate(seq.images):
        frame = tracker.update(image)
        hidden = ~seq.visible[t]
        assert np.array_equal(frame.inferred, hidden)
        assert not (frame.valid & frame.inferred).any()
        truth = seq.positions[t] - seq.reference
        inferred_err.extend(np.linalg.norm(frame.flow_px - truth, axis=1)[hidden])
    assert np.percentile(inferred_err, 90) < 0.25 * gelsight.markers.pitch_px


def test_dark_and_empty_frames_are_invalid_and_keep_the_track(gelsight):
    seq = synthetic_sequence(gelsight, "shear", n_frames=30, seed=5)
    tracker = MarkerTracker(gelsight, TrackerConfig(auto_rezero_s=None))
    renderer = TactileImageRenderer(gelsight)
    blank = renderer.render(reference_grid(gelsight), visible=np.zeros(63, bool))
    for t, image in enumerate(seq.images):
        if t == 15:
            dark = tracker.update(np.zeros_like(image))
            empty = tracker.update(blank)
            for bad in (dark, empty):
                assert not bad.frame_valid and not bad.valid.any()
                assert np.allclose(bad.flow_px, frame.flow_px)  # noqa: F821 - previous frame
        frame = tracker.update(image)
        assert frame.frame_valid
    truth = seq.positions[-1] - seq.reference
    assert np.sqrt(np.mean((frame.flow_px - truth) ** 2)) < 0.1


def test_bad_images_are_refused_with_a_clear_error(gelsight):
    tracker = MarkerTracker(gelsight)
    with pytest.raises(InputError, match="640x480 but the gelsight-mini working image is 320x240"):
        tracker.update(np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(InputError, match="uint8"):
        tracker.update(np.zeros((240, 320, 3), np.float32))
    with pytest.raises(InputError, match="shape"):
        tracker.update(np.zeros((240, 320, 2), np.uint8))


def test_reference_must_match_the_profile_grid(gelsight):
    renderer = TactileImageRenderer(gelsight)
    visible = np.ones(63, bool)
    visible[[3, 40]] = False
    image = renderer.render(reference_grid(gelsight), visible=visible)
    with pytest.raises(GridMismatchError, match=r"found 61 markers .* 7x9 = 63"):
        MarkerTracker(gelsight).update(image)
    auto = MarkerTracker(gelsight, TrackerConfig(grid="auto")).update(image)
    assert auto.marker_count == 61
    with pytest.raises(GridMismatchError, match="no markers"):
        MarkerTracker(gelsight).update(
            renderer.render(reference_grid(gelsight), visible=~visible & False)
        )


def test_reference_order_is_row_major(gelsight):
    seq = synthetic_sequence(gelsight, "rest", n_frames=2, grid_rotation_rad=np.radians(4))
    frame = MarkerTracker(gelsight).update(seq.images[0])
    assert np.abs(frame.reference_px - seq.reference).max() < 0.1


def test_reset_reference_rezeroes_and_keeps_identities(gelsight):
    seq = synthetic_sequence(gelsight, "shear", n_frames=30, seed=6)
    tracker = MarkerTracker(gelsight, TrackerConfig(auto_rezero_s=None))
    for image in seq.images[:20]:
        frame = tracker.update(image)
    assert np.abs(frame.flow_px).max() > 5
    tracker.reset_reference()
    after = tracker.update(seq.images[20])
    assert np.abs(after.flow_px).max() < 1e-9
    for image in seq.images[21:]:
        last = tracker.update(image)
    truth = seq.positions[-1] - seq.positions[20]
    assert np.sqrt(np.mean((last.flow_px - truth) ** 2)) < 0.1


def test_auto_rezero_removes_drift_at_rest_but_not_a_held_contact(gelsight):
    renderer = TactileImageRenderer(gelsight)
    ref = reference_grid(gelsight)
    config = TrackerConfig(auto_rezero_s=1.0, rezero_max_flow_px=1.5)
    drift = MarkerTracker(gelsight, config)
    drift.update(renderer.render(ref), time_ns=0)
    for k in range(1, 60):  # 0.8 px of drift, then 2 s at rest at 25 fps
        frame = drift.update(renderer.render(ref + [min(k, 8) * 0.1, 0.0]), time_ns=k * 40_000_000)
    assert np.abs(frame.flow_px).max() < 0.05
    held = MarkerTracker(gelsight, config)
    held.update(renderer.render(ref), time_ns=0)
    for k in range(1, 60):  # a contact pushing 6 px, held still for 2 s
        frame = held.update(renderer.render(ref + [min(k, 10) * 0.6, 0.0]), time_ns=k * 40_000_000)
    assert np.allclose(frame.flow_px[:, 0], 6.0, atol=0.1)
