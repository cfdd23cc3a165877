"""Synthetic optical tactile sensor: reference grid, marker field model, renderer, sequences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactar.tactile._profile import load_profile
from tactar.tactile.synth import (
    Contact,
    MarkerFieldModel,
    SyntheticSequence,
    TactileImageRenderer,
    reference_grid,
    synthetic_sequence,
)

KINDS = ("rest", "press", "shear", "twist", "poke", "slide")
BACKGROUND = (232.0, 208.0, 184.0)


@pytest.fixture(scope="module")
def mini():
    return load_profile("gelsight-mini")


@pytest.fixture(scope="module")
def model(mini):
    return MarkerFieldModel(mini)


def _centroids(image: np.ndarray, positions: np.ndarray, half: int) -> np.ndarray:
    """Darkness-weighted centroid of each dot in a (2 half + 1)^2 window: (N, 2) px."""
    dark = (np.asarray(BACKGROUND) - image.astype(np.float64)).sum(axis=-1)
    out = []
    for x, y in positions:
        ix, iy = round(x), round(y)
        win = dark[iy - half : iy + half + 1, ix - half : ix + half + 1]
        yy, xx = np.mgrid[iy - half : iy + half + 1, ix - half : ix + half + 1]
        out.append([(win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()])
    return np.array(out)


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True in a 1-D bool array."""
    edges = np.diff(np.r_[0, flags.astype(int), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(s), int(e - s)) for s, e in zip(starts, ends, strict=True)]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z of the 2-D cross product, broadcasting over leading dimensions."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _angle(v: np.ndarray) -> np.ndarray:
    return np.arctan2(v[..., 1], v[..., 0])


# --- reference grid -------------------------------------------------------------------


def test_reference_grid_is_row_major_centred_at_pitch(mini):
    grid = reference_grid(mini)
    assert grid.shape == (63, 2) and grid.dtype == np.float64
    np.testing.assert_allclose(grid.mean(axis=0), [159.5, 119.5])
    np.testing.assert_allclose(grid[1] - grid[0], [33.0, 0.0])  # next column: +x
    np.testing.assert_allclose(grid[9] - grid[0], [0.0, 33.0])  # next row: +y
    assert grid[:, 0].min() > 0 and grid[:, 0].max() < 319
    assert grid[:, 1].min() > 0 and grid[:, 1].max() < 239


def test_reference_grid_rotation_offset_and_seeded_jitter(mini):
    grid = reference_grid(mini, rotation_rad=0.1, offset_px=(3.0, -2.0))
    np.testing.assert_allclose(grid.mean(axis=0), [162.5, 117.5])
    step = grid[1] - grid[0]
    assert np.linalg.norm(step) == pytest.approx(33.0)
    assert _angle(step) == pytest.approx(0.1)
    a = reference_grid(mini, jitter_px=0.5, rng=7)
    b = reference_grid(mini, jitter_px=0.5, rng=np.random.default_rng(7))
    c = reference_grid(mini, jitter_px=0.5, rng=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert 0.3 < np.std(a - reference_grid(mini)) < 0.7


def test_reference_grid_rejects_force_profile_and_bad_jitter(mini):
    with pytest.raises(ValueError, match="optical"):
        reference_grid(load_profile("ft-6axis"))
    with pytest.raises(ValueError, match="jitter_px"):
        reference_grid(mini, jitter_px=-1.0)


# --- renderer ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["gelsight-mini", "mctac-5x5", "mctac-5x7"])
def test_rendered_dot_centroids_equal_true_centres(name):
    profile = load_profile(name)
    positions = reference_grid(profile, jitter_px=3.0, rng=1)  # arbitrary sub-pixel centres
    image = TactileImageRenderer(profile).render(positions)
    assert image.shape == (240, 320, 3) and image.dtype == np.uint8
    half = math.ceil(profile.markers.radius_px) + 3
    error = np.abs(_centroids(image, positions, half) - positions)
    assert error.max() < 0.01


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(20.0, 300.0),
    y=st.floats(20.0, 220.0),
    radius=st.floats(3.0, 8.0),
)
def test_any_single_dot_centroid_is_exact(mini, x, y, radius):
    renderer = TactileImageRenderer(mini, radius_px=radius)
    positions = np.array([[x, y]])
    image = renderer.render(positions)
    error = np.abs(_centroids(image, positions, math.ceil(radius) + 3) - positions)
    assert error.max() < 0.01


def test_coverage_area_follows_radius_scale(mini):
    renderer = TactileImageRenderer(mini)
    grid = reference_grid(mini, jitter_px=2.0, rng=3)
    base = renderer.coverage(grid).sum()
    assert base == pytest.approx(63 * math.pi * 4.0**2, rel=1e-3)
    grown = renderer.coverage(grid, radius_scale=np.full(63, 1.5)).sum()
    assert grown == pytest.approx(1.5**2 * base, rel=1e-3)


def test_hidden_markers_are_not_drawn(mini):
    renderer = TactileImageRenderer(mini)
    grid = reference_grid(mini)
    visible = np.ones(63, bool)
    visible[[0, 31]] = False
    image = renderer.render(grid, visible=visible)
    for j in (0, 31):
        x, y = np.rint(grid[j]).astype(int)
        window = image[y - 8 : y + 9, x - 8 : x + 9]
        assert np.all(window == np.array(BACKGROUND, np.uint8))
    x, y = np.rint(grid[1]).astype(int)
    assert image[y, x].max() < 100  # a visible neighbour is dark


def test_dots_across_the_border_are_drawn_partly(mini):
    renderer = TactileImageRenderer(mini)
    inside = np.array([[-2.0, 100.0], [321.5, 50.0], [160.0, 238.7]])
    far = np.array([[-50.0, -50.0], [1000.0, 120.0]])
    image = renderer.render(inside)
    assert image[100, 0].max() < 150  # left edge, centre 2 px outside
    assert image[50, 319].max() < 150  # right edge
    assert image[239, 160].max() < 100  # bottom edge, centre inside
    np.testing.assert_array_equal(renderer.render(np.concatenate([inside, far])), image)


def test_degraded_render_is_noisy_blurred_and_seeded(mini):
    grid = reference_grid(mini)
    clean = TactileImageRenderer(mini).render(grid).astype(np.float64)
    noisy = TactileImageRenderer(mini, seed=3, noise_sigma=7 / 255).render(grid).astype(float)
    assert np.std(noisy - clean) == pytest.approx(7.0, rel=0.1)
    a = TactileImageRenderer(mini, seed=3, noise_sigma=7 / 255, blur_sigma_px=1.0)
    b = TactileImageRenderer(mini, seed=3, noise_sigma=7 / 255, blur_sigma_px=1.0)
    c = TactileImageRenderer(mini, seed=4, noise_sigma=7 / 255, blur_sigma_px=1.0)
    first = a.render(grid)
    np.testing.assert_array_equal(first, b.render(grid))
    assert not np.array_equal(first, c.render(grid))
    assert not np.array_equal(first, a.render(grid))  # fresh noise every frame
    blurred = TactileImageRenderer(mini, blur_sigma_px=1.0).render(grid).astype(float)
    x, y = np.rint(grid[31]).astype(int)
    assert blurred[y, x].mean() > clean[y, x].mean()  # the dot core is softened
    lit = TactileImageRenderer(mini, uneven_lighting=0.5).render(np.empty((0, 2)))
    grey = lit.astype(float).mean(axis=-1)
    assert grey[120, 160] - grey[0, 0] > 10  # vignette: darker corners


def test_render_writes_into_out(mini):
    renderer = TactileImageRenderer(mini)
    out = np.zeros((240, 320, 3), np.uint8)
    result = renderer.render(reference_grid(mini), out=out)
    assert result is out and out.max() > 0


def test_renderer_rejects_bad_input(mini):
    renderer = TactileImageRenderer(mini)
    grid = reference_grid(mini)
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        renderer.render(np.zeros((63, 3)))
    with pytest.raises(ValueError, match="finite"):
        renderer.render(np.full((2, 2), np.nan))
    with pytest.raises(ValueError, match=r"visible must have shape \(63,\)"):
        renderer.render(grid, visible=np.ones(62, bool))
    with pytest.raises(ValueError, match="radius_scale"):
        renderer.render(grid, radius_scale=-np.ones(63))
    with pytest.raises(ValueError, match="out must be"):
        renderer.render(grid, out=np.zeros((240, 320), np.uint8))
    with pytest.raises(ValueError, match="noise_sigma"):
        TactileImageRenderer(mini, noise_sigma=-0.1)


# --- field model ------------------------------------------------------------------------


def test_no_contact_no_displacement(model, mini):
    grid = reference_grid(mini)
    np.testing.assert_array_equal(model.displacement_px(grid, []), np.zeros((63, 2)))
    zero = model.displacement_px_arrays(grid, center_mm=np.zeros((0, 2)), depth_mm=np.zeros(0))
    np.testing.assert_array_equal(zero, np.zeros((63, 2)))
    np.testing.assert_array_equal(model.radius_scale(grid, []), np.ones(63))


def test_pixel_gel_frame_round_trip(model):
    np.testing.assert_allclose(model.to_gel_mm([159.5, 119.5]), [0.0, 0.0])
    np.testing.assert_allclose(model.to_gel_mm([169.5, 119.5]), [0.63, 0.0])
    points = np.array([[3.0, 4.0], [300.0, 7.5]])
    np.testing.assert_allclose(model.to_pixel(model.to_gel_mm(points)), points)


def test_pure_shear_moves_the_centre_by_the_shear_and_decays(model):
    centre_mm = np.array([1.0, -0.5])
    shear_mm = np.array([0.8, 0.3])
    contact = Contact(tuple(centre_mm), 0.0, tuple(shear_mm))
    radii_mm = np.array([0.0, 1.0, 2.5, 5.0, 10.0, 12.5])
    points = model.to_pixel(centre_mm + radii_mm[:, None] * [0.6, 0.8])
    u_mm = model.displacement_px(points, [contact]) * model.mm_per_px
    np.testing.assert_allclose(u_mm[0], shear_mm, atol=1e-12)  # exactly the shear
    parallel = u_mm @ shear_mm / np.linalg.norm(shear_mm) ** 2
    np.testing.assert_allclose(_cross(u_mm, shear_mm), 0.0, atol=1e-12)  # a translation
    assert np.all(np.diff(parallel) < 0)  # decays with distance
    np.testing.assert_allclose(parallel, np.exp(-(radii_mm**2) / (2 * 2.5**2)))
    assert parallel[-1] < 1e-3  # 5 sigma away: nothing


def test_twist_rotates_the_centre_by_the_angle(model):
    theta = 0.4
    centre_mm = np.array([-2.0, 1.0])
    contact = Contact(tuple(centre_mm), 0.0, twist_rad=theta)
    phi = np.linspace(0.0, 2 * math.pi, 12, endpoint=False)
    ring = centre_mm + 0.05 * np.stack([np.cos(phi), np.sin(phi)], axis=1)  # 0.05 mm out
    points = model.to_pixel(ring)
    moved = model.to_gel_mm(points + model.displacement_px(points, [contact]))
    d0, d1 = ring - centre_mm, moved - centre_mm
    turned = np.angle(np.exp(1j * (_angle(d1) - _angle(d0))))
    np.testing.assert_allclose(turned, theta, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(d1, axis=1), 0.05, rtol=1e-9)  # rigid
    # positive twist turns +x towards +y (clockwise in the displayed image)
    u = model.displacement_px(model.to_pixel([centre_mm + np.array([1.0, 0.0])]), [contact])
    assert u[0, 1] > 0
    # far away it fades: 5 sigma out the rotation is tiny
    far = model.to_pixel([centre_mm + np.array([9.5, 0.0])])
    assert np.linalg.norm(model.displacement_px(far, [contact])) * model.mm_per_px < 1e-4


def test_twist_is_clipped(mini):
    model = MarkerFieldModel(mini, max_twist_rad=0.3)
    point = model.to_pixel([[0.01, 0.0]])
    big = model.displacement_px(point, [Contact((0.0, 0.0), 0.0, twist_rad=2.0)])
    limit = model.displacement_px(point, [Contact((0.0, 0.0), 0.0, twist_rad=0.3)])
    np.testing.assert_allclose(big, limit)


def test_press_is_radially_outward(model, mini):
    grid = reference_grid(mini, jitter_px=1.0, rng=2)
    centre_mm = np.array([0.7, 0.4])
    u = model.displacement_px(grid, [Contact(tuple(centre_mm), 1.2)])
    radial = model.to_gel_mm(grid) - centre_mm
    outward = np.einsum("ij,ij->i", u, radial)
    near = np.linalg.norm(radial, axis=1) < 3.0
    assert np.all(outward[near] > 0)
    assert np.all(outward > -1e-12)
    np.testing.assert_allclose(_cross(u, radial), 0.0, atol=1e-9)
    # peak radial displacement a * depth * sigma * exp(-1/2) at one sigma
    at_sigma = model.to_pixel([centre_mm + np.array([1.0, 0.0])])
    u_mm = model.displacement_px(at_sigma, [Contact(tuple(centre_mm), 1.2)]) * model.mm_per_px
    np.testing.assert_allclose(u_mm[0], [1.2 * math.exp(-0.5), 0.0], atol=1e-12)
    # printed dots at the centre grow under the press
    scale = model.radius_scale(model.to_pixel([centre_mm]), [Contact(tuple(centre_mm), 1.2)])
    assert scale[0] > 1.2


def test_contacts_superpose_and_fast_path_matches(model, mini):
    grid = reference_grid(mini)
    a = Contact((1.0, 0.5), 0.8, (0.4, -0.2), 0.3)
    b = Contact((-3.0, -1.0), 0.3, (-0.1, 0.5), -0.2)
    both = model.displacement_px(grid, [a, b])
    np.testing.assert_allclose(
        both, model.displacement_px(grid, [a]) + model.displacement_px(grid, [b]), atol=1e-12
    )
    fast = model.displacement_px_arrays(
        grid,
        center_mm=[a.center_mm, b.center_mm],
        depth_mm=[a.depth_mm, b.depth_mm],
        shear_mm=[a.shear_mm, b.shear_mm],
        twist_rad=[a.twist_rad, b.twist_rad],
    )
    np.testing.assert_allclose(fast, both, atol=1e-12)
    # leading batch dimension: frames
    scale = np.linspace(0.0, 1.0, 5)
    batch = model.displacement_px_arrays(
        grid,
        center_mm=np.broadcast_to(np.array([a.center_mm]), (5, 1, 2)),
        depth_mm=scale[:, None] * a.depth_mm,
    )
    assert batch.shape == (5, 63, 2)
    for t in range(5):
        expected = model.displacement_px(grid, [Contact(a.center_mm, scale[t] * a.depth_mm)])
        np.testing.assert_allclose(batch[t], expected, atol=1e-12)


def test_field_model_rejects_bad_input(model, mini):
    grid = reference_grid(mini)
    with pytest.raises(ValueError, match=r"points_px must have shape \(N, 2\)"):
        model.displacement_px(grid.ravel(), [])
    with pytest.raises(ValueError, match="depth_mm must have shape"):
        model.displacement_px_arrays(grid, center_mm=np.zeros((2, 2)), depth_mm=np.zeros(3))
    with pytest.raises(ValueError, match="center_mm must have shape"):
        model.displacement_px_arrays(grid, center_mm=np.zeros(2), depth_mm=np.zeros(1))
    with pytest.raises(ValueError, match="shear_mm must have shape"):
        model.displacement_px_arrays(
            grid, center_mm=np.zeros((1, 2)), depth_mm=np.zeros(1), shear_mm=np.zeros(2)
        )
    with pytest.raises(ValueError, match="Contact objects"):
        model.displacement_px(grid, [((0.0, 0.0), 1.0)])
    with pytest.raises(ValueError, match="depth_mm"):
        Contact((0.0, 0.0), -0.1)
    with pytest.raises(ValueError, match="center_mm"):
        Contact((0.0, 0.0, 1.0), 0.1)
    with pytest.raises(ValueError, match="twist_rad"):
        Contact((0.0, 0.0), 0.1, twist_rad=math.nan)
    with pytest.raises(ValueError, match="sigma_shear_mm"):
        MarkerFieldModel(mini, sigma_shear_mm=0.0)


# --- sequences --------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_sequence_shapes_reference_frame_and_smooth_motion(mini, kind):
    seq = synthetic_sequence(mini, kind, seed=5, degraded=True)
    assert isinstance(seq, SyntheticSequence)
    assert seq.images.shape == (40, 240, 320, 3) and seq.images.dtype == np.uint8
    assert seq.positions.shape == (40, 63, 2) and seq.positions.dtype == np.float64
    assert seq.visible.shape == (40, 63) and seq.visible.dtype == bool and seq.visible.all()
    assert len(seq.contacts) == 40 and seq.contacts[0] == ()
    np.testing.assert_array_equal(seq.reference, reference_grid(mini))
    np.testing.assert_array_equal(seq.positions[0], seq.reference)
    step = np.linalg.norm(np.diff(seq.positions, axis=0), axis=-1)
    assert step.max() < 0.5 * 33.0
    if kind != "rest":
        assert np.linalg.norm(seq.flow, axis=-1).max() > 0.1 * 33.0  # something happens
    else:
        assert not seq.flow.any()


@pytest.mark.parametrize("kind", KINDS)
def test_sequences_are_reproducible_from_the_seed(mini, kind):
    a = synthetic_sequence(mini, kind, seed=11, n_frames=12, degraded=True, dropout=0.1)
    b = synthetic_sequence(mini, kind, seed=11, n_frames=12, degraded=True, dropout=0.1)
    c = synthetic_sequence(mini, kind, seed=12, n_frames=12, degraded=True, dropout=0.1)
    np.testing.assert_array_equal(a.images, b.images)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.visible, b.visible)
    assert not np.array_equal(a.images, c.images)


def test_shear_sequence_moves_the_centre_up_to_amplitude_pitches(mini):
    seq = synthetic_sequence(mini, "shear", direction_rad=0.5)
    flow = np.linalg.norm(seq.flow[-1], axis=-1)
    pitch = 33.0
    assert flow[31] == pytest.approx(1.5 * pitch)  # centre marker sits on the contact
    assert _angle(seq.flow[-1, 31]) == pytest.approx(0.5)
    assert flow.max() == pytest.approx(1.5 * pitch)
    assert (flow > 0.5 * pitch).sum() >= 8  # beyond the reach of reference matching
    r_mm = np.linalg.norm(MarkerFieldModel(mini).to_gel_mm(seq.reference), axis=1)
    assert np.all(flow[r_mm > 7.5] < 0.05 * pitch)  # far markers barely move
    (contact,) = seq.contacts[-1]
    np.testing.assert_allclose(np.hypot(*contact.shear_mm), 1.5 * 33.0 * 0.063)


def test_twist_sequence_rotates_the_central_patch(mini):
    seq = synthetic_sequence(mini, "twist", amplitude=0.5236)
    d0 = seq.reference - seq.reference[31]
    d1 = seq.positions[-1] - seq.positions[-1][31]
    ring = np.abs(np.linalg.norm(d0, axis=1) - 33.0) < 1e-9  # the 4 nearest neighbours
    assert ring.sum() == 4
    turned = np.angle(np.exp(1j * (_angle(d1[ring]) - _angle(d0[ring]))))
    r_mm = 33.0 * 0.063
    np.testing.assert_allclose(turned, 0.5236 * math.exp(-(r_mm**2) / (2 * 1.9**2)))
    np.testing.assert_allclose(np.linalg.norm(d1[ring], axis=1), 33.0)


def test_press_sequence_dilates(mini):
    seq = synthetic_sequence(mini, "press")
    radial = seq.reference - seq.reference[31]
    outward = np.einsum("ij,ij->i", seq.flow[-1], radial)
    assert np.all(outward >= -1e-9)
    assert (outward > 1.0).sum() >= 4
    np.testing.assert_allclose(seq.flow[-1, 31], 0.0, atol=1e-12)
    assert seq.contacts[-1][0].depth_mm == pytest.approx(1.5)


def test_slide_sequence_travels_and_lifts_off(mini):
    seq = synthetic_sequence(mini, "slide", direction_rad=0.0)
    xs = [c[0].center_mm[0] for c in seq.contacts if c]
    assert np.all(np.diff(xs) > 0) and xs[-1] - xs[0] > 2 * 33 * 0.063
    np.testing.assert_allclose(seq.positions[-1], seq.reference, atol=1e-9)  # lifted off
    assert np.linalg.norm(seq.flow[20], axis=-1).max() > 0.2 * 33


def test_poke_sequence_has_many_separate_pokes(mini):
    seq = synthetic_sequence(mini, "poke", n_frames=200, seed=2)
    centres = {c[0].center_mm for c in seq.contacts if c}
    assert len(centres) >= 6
    moving = np.linalg.norm(seq.flow, axis=-1).max(axis=-1)
    assert (moving < 1e-6).sum() >= 6  # unloaded frames between pokes
    assert moving.max() > 0.3 * 33
    assert np.linalg.norm(np.diff(seq.positions, axis=0), axis=-1).max() < 0.5 * 33


def test_dropout_hides_markers_for_consecutive_frames(mini):
    seq = synthetic_sequence(mini, "rest", n_frames=40, dropout=0.1, seed=4)
    assert seq.visible[0].all()
    hidden = ~seq.visible[1:]
    np.testing.assert_array_equal(hidden.sum(axis=1), round(0.1 * 63))
    for j in range(63):
        for start, length in _runs(hidden[:, j]):
            assert length <= 5
            assert length >= 2 or start + length == hidden.shape[0]  # only cut by the end
    t, j = np.argwhere(~seq.visible)[0]
    x, y = np.rint(seq.positions[t, j]).astype(int)
    assert np.all(seq.images[t, y - 8 : y + 9, x - 8 : x + 9] == np.array(BACKGROUND, np.uint8))


def test_degraded_changes_images_not_truth(mini):
    clean = synthetic_sequence(mini, "shear", n_frames=8, seed=1)
    rough = synthetic_sequence(mini, "shear", n_frames=8, seed=1, degraded=True)
    np.testing.assert_array_equal(clean.positions, rough.positions)
    assert np.abs(clean.images.astype(int) - rough.images.astype(int)).mean() > 3


def test_sequence_rejects_bad_input(mini):
    with pytest.raises(ValueError, match="unknown kind 'squeeze'"):
        synthetic_sequence(mini, "squeeze")
    with pytest.raises(ValueError, match="n_frames"):
        synthetic_sequence(mini, "press", n_frames=0)
    with pytest.raises(ValueError, match="dropout"):
        synthetic_sequence(mini, "press", dropout=1.0)
    with pytest.raises(ValueError, match="amplitude"):
        synthetic_sequence(mini, "press", amplitude=-1.0)
    with pytest.raises(ValueError, match="center_mm"):
        synthetic_sequence(mini, "press", center_mm=(0.0,))
