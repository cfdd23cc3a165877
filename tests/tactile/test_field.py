"""3D deformation field and arrows in the TCP frame."""

import numpy as np
import pytest

from tactar.tactile import MarkerTracker, load_profile, marker_arrows, wrench_arrows
from tactar.tactile._types import MarkerFrame
from tactar.tactile.baseline import DisplayBaseline
from tactar.tactile.synth import reference_grid, synthetic_sequence


@pytest.fixture(scope="module")
def gelsight():
    return load_profile("gelsight-mini")


def _frame(profile, flow):
    ref = reference_grid(profile)
    n = ref.shape[0]
    return MarkerFrame(0, 0, ref, flow, np.ones(n, bool), np.zeros(n, bool), True, (320, 240))


def test_rest_arrows_start_on_the_gel_in_the_tcp_frame(gelsight):
    frame = _frame(gelsight, np.zeros((63, 2)))
    arrows = marker_arrows(gelsight, frame)
    assert arrows.count == 63
    assert np.allclose(arrows.start_tcp, arrows.end_tcp)
    T = gelsight.mount.T_tcp_sensor
    # the gel lies in a plane through the mount position, normal = gel z in the TCP frame
    normal = T.rotation[:, 2]
    offsets = (arrows.start_tcp - T.position) @ normal
    assert np.allclose(offsets, gelsight.display.z_offset_m, atol=1e-6)
    # the grid spans ~ 8 pitches * 33 px * 0.063 mm/px = 16.6 mm across
    span = np.ptp(arrows.start_tcp, axis=0)
    assert 0.015 < span.max() < 0.02


def test_shear_points_along_the_image_x_axis_mapped_by_the_mount(gelsight):
    flow = np.zeros((63, 2))
    flow[:, 0] = 10.0  # 10 px to the image right everywhere
    arrows = marker_arrows(gelsight, _frame(gelsight, flow))
    direction = arrows.end_tcp - arrows.start_tcp
    expected = gelsight.mount.T_tcp_sensor.rotation[:, 0] * 10 * 0.063e-3 * 3.0
    assert np.allclose(direction, expected, atol=1e-7)
    assert np.allclose(arrows.heat, np.linalg.norm(expected) / gelsight.display.max_length_m)


def test_press_sinks_arrows_into_the_gel(gelsight):
    seq = synthetic_sequence(gelsight, "press", n_frames=20)
    tracker = MarkerTracker(gelsight)
    for image in seq.images:
        frame = tracker.update(image)
    arrows = marker_arrows(gelsight, frame)
    normal = gelsight.mount.T_tcp_sensor.rotation[:, 2]
    dz = (arrows.end_tcp - arrows.start_tcp) @ normal
    centre = np.argmin(np.linalg.norm(frame.reference_px - [159.5, 119.5], axis=1))
    assert dz[centre] < -1e-4  # dilation shows as arrows pointing into the gel
    assert dz[centre] < np.median(dz)


def test_wrench_arrows_scale_and_clamp():
    ft = load_profile("ft-6axis")
    arrows = wrench_arrows(ft, np.array([10.0, 0, 0, 0, 0, 0.5]))
    force = arrows.end_tcp[0] - arrows.start_tcp[0]
    torque = arrows.end_tcp[1] - arrows.start_tcp[1]
    assert np.allclose(force, [10 * ft.force.force_scale_m_per_n, 0, 0])
    assert np.allclose(torque, [0, 0, 0.5 * ft.force.torque_scale_m_per_nm])
    huge = wrench_arrows(ft, np.array([0, 0, 1e4, 0, 0, 0]))
    assert np.isclose(np.linalg.norm(huge.end_tcp[0] - huge.start_tcp[0]), ft.force.max_length_m)
    assert huge.heat[0] == 1.0
    with pytest.raises(ValueError, match="finite"):
        wrench_arrows(ft, np.array([np.nan, 0, 0, 0, 0, 0]))


def test_display_baseline_rezeroes_on_stable_grasp_only_for_display():
    baseline = DisplayBaseline()
    squeeze = np.full((63, 2), 4.0)
    baseline.observe_flow(squeeze)
    for _ in range(29):
        baseline.observe_gripper(0.030, 20.0)
    assert baseline.baseline_px is None  # not yet 30 stable samples
    baseline.observe_gripper(0.030, 20.0)
    assert baseline.stability.state == "closed"
    shear = squeeze + [1.0, 0.0]
    assert np.allclose(baseline.display_flow(shear), [1.0, 0.0])
    assert np.allclose(shear, squeeze + [1.0, 0.0])  # the raw flow is untouched
    baseline.observe_gripper(0.060, 1.0)  # opened
    assert baseline.baseline_px is None
    assert np.allclose(baseline.display_flow(shear), shear)


def test_moving_gripper_is_not_stable():
    baseline = DisplayBaseline()
    baseline.observe_flow(np.zeros((63, 2)))
    for k in range(40):
        baseline.observe_gripper(0.03 - k * 1e-4, 20.0)  # still closing: 4 mm over the window
    assert baseline.stability.state == "moving"
    assert baseline.baseline_px is None
