"""PCA embedding fit, apply, files, and the shipped default."""

import numpy as np
import pytest

from tactar.errors import ConfigError, InputError
from tactar.tactile import fit_pca, load_pca_for, load_profile
from tactar.tactile.pca import TactilePCA, packaged_pca_path, plot_reconstruction
from tactar.tactile.synth import synthetic_sequence


@pytest.fixture(scope="module")
def flows():
    profile = load_profile("gelsight-mini")
    seqs = [synthetic_sequence(profile, "poke", seed=s, n_frames=60) for s in range(6)]
    return np.concatenate([s.positions - s.reference for s in seqs])


def test_fit_reconstructs_and_error_decreases(flows):
    pca = fit_pca(flows, n_components=15, sensor="gelsight-mini")
    assert pca.components.shape == (15, 126)
    assert np.allclose(pca.components @ pca.components.T, np.eye(15), atol=1e-9)
    rmse = pca.reconstruction_rmse_px
    assert np.all(np.diff(rmse) <= 1e-9)
    assert rmse[15] < 0.25 * rmse[0]
    z = pca.transform(flows)
    assert z.shape == (flows.shape[0], 15)
    back = pca.inverse_transform(z)
    measured = np.sqrt(np.mean(np.sum((back - flows) ** 2, axis=-1)))
    assert np.isclose(measured, rmse[15], rtol=1e-6)
    assert pca.transform(flows[0]).shape == (15,)


def test_save_load_and_plot(tmp_path, flows):
    pca = fit_pca(flows, n_components=5, sensor="gelsight-mini")
    path = pca.save(tmp_path / "pca" / "gelsight-mini.npz")
    loaded = TactilePCA.load(path)
    assert loaded.sensor == "gelsight-mini" and loaded.n_components == 5
    assert np.allclose(loaded.transform(flows[:3]), pca.transform(flows[:3]))
    # the user's file wins over the shipped one
    assert load_pca_for("gelsight-mini", search=[tmp_path / "pca"]).n_components == 5
    png = plot_reconstruction(pca, tmp_path / "plot.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_wrong_inputs_are_refused(tmp_path, flows):
    pca = fit_pca(flows, n_components=5, sensor="gelsight-mini")
    with pytest.raises(InputError, match=r"expects flow of shape \(\.\.\., 63, 2\)"):
        pca.transform(np.zeros((25, 2)))
    with pytest.raises(InputError, match="frames, markers, 2"):
        fit_pca(np.zeros((10, 63)), sensor="x")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a tactar PCA file"):
        TactilePCA.load(bad)
    with pytest.raises(ConfigError, match="tactar pca fit"):
        load_pca_for("no-such-sensor", search=[tmp_path])


@pytest.mark.parametrize("sensor", ["gelsight-mini", "mctac-5x5", "mctac-5x7"])
def test_shipped_default_is_fitted_on_the_simulated_sensor(sensor):
    assert packaged_pca_path(sensor).is_file()
    pca = load_pca_for(sensor, search=[])
    profile = load_profile(sensor)
    assert pca.sensor == sensor and pca.n_components == 15
    assert pca.marker_count == profile.markers.count
    held_out = np.concatenate(
        [synthetic_sequence(profile, "poke", seed=900 + k, n_frames=40).flow for k in range(8)]
    )
    residual = pca.inverse_transform(pca.transform(held_out)) - held_out
    # 15 components keep more than half of the energy of unseen simulated pokes
    assert np.sum(residual**2) < 0.5 * np.sum(held_out**2)


def test_pca_fit_reads_recorded_episodes(tmp_path):
    """`tactar pca fit` on a recordings folder pools the sensor's recorded marker flow."""
    import subprocess

    from tactar.record import Recorder, RecorderConfig, SensorInfo
    from tactar.tactile import MarkerTracker
    from tests.conftest import tactar_command

    profile = load_profile("gelsight-mini")
    config = RecorderConfig(
        out_dir=tmp_path / "recordings",
        task="poke",
        sensors={"left": SensorInfo(profile="gelsight-mini", arm="main")},
    )
    with Recorder(config) as recorder:
        for seed in range(2):
            recorder.start_episode()
            tracker = MarkerTracker(profile)
            seq = synthetic_sequence(profile, "poke", seed=seed, n_frames=30)
            for t, image in enumerate(seq.images):
                recorder.write_marker_frame("left", tracker.update(image, time_ns=t * 40_000_000))
            recorder.stop_episode("success")
    out = tmp_path / "pca.npz"
    result = subprocess.run(
        [
            *tactar_command(),
            "pca",
            "fit",
            str(tmp_path / "recordings"),
            "-d",
            "4",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "on 60 frames x 63 markers" in result.stdout
    assert TactilePCA.load(out).n_components == 4
